"""The centralised optimum: LQR on the global error system, and the quadratic cost of any shared local gain.

The stacked local errors obey `edot = A_g e + B_g u` with `A_g = I_N (x) [[0, I2], [0, 0]]` and
`B_g = M (x) [0; I2]`, `M = L + B` (the reference acceleration is a disturbance that does not change the
cost comparison). The cost integrand summed over agents is `e'e + u' R_g u`, `R_g = diag(R_ii + R_ij d_j) (x) I2`.
A shared local gain `K` (2x4) applies `u_i = -K e_i` on every robot. Costs from an initial error `e0` are
`e0' P e0`; the sampled (10 Hz) version holds `u` over each step and charges `dt (e'Qe + u'Ru)` per step.

Every equation is solved by scipy.linalg's O(n^3) solvers for it, on the structure that makes n small:
- the x and y axes obey the same equations (`A_g`, `B_g`, `Q_g`, `R_g` are all `(x) I2` in the error's
  `(e_qx, e_qy, e_px, e_py)` order), so the Riccati equation (`solve_continuous_are`, `solve_discrete_are`)
  is solved on one axis's 2N states and lifted back: 8 times less work than on the 4N;
- a shared gain's closed loop `I (x) A_l - M (x) B_l K` is block diagonal in the eigenbasis `U (x) I4` of the
  symmetric `M` (mode k: `F_k = A_l - lambda_k B_l K`), so its Schur form, the first step of Bartels-Stewart, is
  one 4x4 per mode, and the rest is one call of LAPACK's triangular Sylvester solver (`trsyl`, as
  `solve_continuous_lyapunov` calls it); the sampled (Stein) equation is first turned into a continuous one
  by the Cayley transform, as `solve_discrete_lyapunov`'s 'bilinear' method does, one mode at a time.
`R_g` need not commute with `M` (degrees differ), so a shared gain's `P` couples every pair of modes.
The zero-order hold is exact in closed form (`A` is nilpotent). scipy.linalg is imported at the first solve:
its import is about 0.2 s, which a `--help` that imports this module does not pay.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property
from types import ModuleType

import numpy as np

from controllers.graph import Array, pinned_laplacian

A_LOCAL = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]])  # one robot: e_q' = e_p, e_p' = u
B_LOCAL = np.vstack([np.zeros((2, 2)), np.eye(2)])
A_AXIS = np.array([[0.0, 1.0], [0.0, 0.0]])  # one robot, one axis: (e_q, e_p); A_LOCAL = A_AXIS (x) I2
B_AXIS = np.array([[0.0], [1.0]])  # B_LOCAL = B_AXIS (x) I2


def _linalg() -> ModuleType:
    import scipy.linalg  # see the module doc: not at import

    return scipy.linalg


def shared_gain(k_q: float, k_p: float) -> Array:
    """The 2x4 gain of `u = -k_q e_q - k_p e_p`."""
    return np.hstack([k_q * np.eye(2), k_p * np.eye(2)])


@dataclass(frozen=True)
class ErrorSystem:
    """The global error system of one graph, with its quadratic cost weights: `M = L + B` (symmetric), each
    robot's input weight `R_ii + R_ij d_i` and the state weight (`Q_g = q I`). The 4N-state matrices `A`, `B`,
    `Q`, `R` are built when asked for; the solvers work on the structure instead."""

    laplacian: Array
    input_weights: Array
    q_weight: float = 1.0
    _held: dict[float, tuple[Array, Array]] = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def from_graph(
        cls, adjacency: Array, pinning: Array, r_self: float = 1.0, r_neighbour: float = 0.3, q_weight: float = 1.0
    ) -> ErrorSystem:
        return cls(pinned_laplacian(adjacency, pinning), r_self + r_neighbour * adjacency.sum(axis=0), q_weight)

    @property
    def agents(self) -> int:
        return len(self.laplacian)

    @cached_property
    def A(self) -> Array:  # the names the literature gives them
        return np.kron(np.eye(self.agents), A_LOCAL)

    @cached_property
    def B(self) -> Array:
        return np.kron(self.laplacian, B_LOCAL)

    @cached_property
    def Q(self) -> Array:
        return self.q_weight * np.eye(4 * self.agents)

    @cached_property
    def R(self) -> Array:
        return np.kron(np.diag(self.input_weights), np.eye(2))

    def discretised(self, dt: float) -> tuple[Array, Array]:
        """Zero-order-hold `(A_d, B_d)` at step `dt`, computed once per `dt`:
        `A` of double integrators squares to zero, so `A_d = I + A dt` and `B_d = (I dt + A dt^2 / 2) B` exactly."""
        if dt not in self._held:
            self._held[dt] = np.eye(len(self.A)) + self.A * dt, (dt * self.B + 0.5 * dt * dt * self.A @ self.B)
        return self._held[dt]

    def global_gain(self, local_gain: Array) -> Array:
        return np.kron(np.eye(self.agents), local_gain)

    def _axis(self, dt: float | None) -> tuple[Array, Array, Array, Array]:
        """`(A, B, Q, R)` of one axis (2N states, N inputs; held and weighted by `dt` if sampled): the whole
        system's are these `(x) I2`."""
        a, b = np.kron(np.eye(self.agents), A_AXIS), np.kron(self.laplacian, B_AXIS)
        q, r = self.q_weight * np.eye(len(a)), np.diag(self.input_weights)
        if dt is None:
            return a, b, q, r
        return np.eye(len(a)) + a * dt, dt * b + 0.5 * dt * dt * a @ b, q * dt, r * dt

    def lqr(self, dt: float | None = None) -> tuple[Array, Array]:
        """The centralised optimum `(K, P)`: continuous if `dt` is None, else sampled at `dt`; one axis's
        Riccati equation, the gain and cost lifted to both axes."""
        linalg = _linalg()
        a, b, q, r = self._axis(dt)
        if dt is None:
            p = linalg.solve_continuous_are(a, b, q, r)
            k = np.linalg.solve(r, b.T @ p)
        else:
            p = linalg.solve_discrete_are(a, b, q, r)
            k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = np.kron(p, np.eye(2))
        return np.kron(k, np.eye(2)), 0.5 * (p + p.T)

    def closed_loop(self, local_gain: Array, dt: float | None = None) -> Array:
        """The whole 4N-state closed loop of a shared gain (the solvers use its modes, `_modes`)."""
        k = self.global_gain(local_gain)
        if dt is None:
            return self.A - self.B @ k
        ad, bd = self.discretised(dt)
        return ad - bd @ k

    @cached_property
    def _eigen(self) -> tuple[Array, Array]:
        """`(lambda, U)` of the symmetric `M`."""
        return np.linalg.eigh(self.laplacian)

    def _modes(self, local_gain: Array, dt: float | None) -> Array:
        """The closed loop's diagonal blocks in the eigenbasis `U (x) I4`, (N, 4, 4): `A_l - lambda_k B_l K`,
        or held at `dt`: `I + A_l dt - lambda_k (I dt + A_l dt^2 / 2) B_l K`."""
        lam = self._eigen[0][:, None, None]
        if dt is None:
            return A_LOCAL - lam * (B_LOCAL @ local_gain)
        hold = dt * np.eye(4) + 0.5 * dt * dt * A_LOCAL
        return np.eye(4) + dt * A_LOCAL - lam * (hold @ B_LOCAL @ local_gain)

    def is_stable(self, local_gain: Array, dt: float | None = None) -> bool:
        return _stable(self._modes(local_gain, dt), dt)

    def shared_cost(self, local_gain: Array, dt: float | None = None) -> Array:
        """Cost matrix `P` of the shared gain (all `inf` if the closed loop is unstable)."""
        modes = self._modes(local_gain, dt)
        if not _stable(modes, dt):
            return np.full((4 * self.agents,) * 2, np.inf)
        n, u = self.agents, self._eigen[1]
        # the stage cost `Q_g + K_g' R_g K_g = q I + diag(r) (x) K'K`, in the eigenbasis, as (N, 4, N, 4) blocks
        spread = u.T @ (self.input_weights[:, None] * u)
        stage = spread[:, None, :, None] * (local_gain.T @ local_gain)[None, :, None, :]
        stage += self.q_weight * np.eye(n)[:, None, :, None] * np.eye(4)[None, :, None, :]
        modal = _modal_lyapunov(modes, stage if dt is None else stage * dt, dt is not None)
        p = np.tensordot(np.tensordot(u, modal, axes=(1, 0)), u, axes=(2, 1)).transpose(0, 1, 3, 2)  # U P U'
        p = p.reshape(4 * n, 4 * n)
        return 0.5 * (p + p.T)


def _modal_lyapunov(modes: Array, stage: Array, sampled: bool) -> Array:
    """`P` of `F'P + PF = -S` (or `F'PF - P = -S` sampled) for the block-diagonal `F = diag(modes)` and the
    (N, 4, N, 4) blocks of `S`, as (N, 4, N, 4) blocks: Bartels-Stewart, the Schur form one block at a time."""
    linalg, n, eye = _linalg(), len(modes), np.eye(4)
    if sampled:  # Cayley: G = (F - I)(F + I)^-1 and W = (F + I)^-1 turn it into G'P + PG = -2 W'SW
        w = np.linalg.inv(modes + eye)
        modes, stage = (modes - eye) @ w, 2.0 * np.einsum("kab,kalc,lcd->kbld", w, stage, w)
    schur = [linalg.schur(f, output="real") for f in modes]
    t, z = linalg.block_diag(*(s[0] for s in schur)), np.stack([s[1] for s in schur])
    c = np.einsum("kab,kalc,lcd->kbld", z, stage, z).reshape(4 * n, 4 * n)  # Z'SZ
    y, scale, info = linalg.lapack.dtrsyl(t, t, -c, trana="T")  # T'Y + YT = -Z'SZ, Y = Z'PZ
    if info < 0:
        raise ValueError(f"trsyl: argument {-info} is invalid")
    return np.einsum("kab,kblc,ldc->kald", z, (y / scale).reshape(n, 4, n, 4), z)  # Z Y Z'


def _stable(modes: Array, dt: float | None) -> bool:
    eig = np.linalg.eigvals(modes)
    return bool(np.all(eig.real < 0) if dt is None else np.all(np.abs(eig) < 1))


def _costs(p: Array, e0: Array) -> Array:
    return np.einsum("si,ij,sj->s", e0, p, e0)


class CostComparison:
    """Ratios `J(K) / J_LQR` on one error system, averaged over fixed initial errors `e0` (rows)."""

    def __init__(self, system: ErrorSystem, e0: Array, dt: float | None = None) -> None:
        self.system, self.e0, self.dt = system, e0, dt
        self._lqr = _costs(system.lqr(dt)[1], e0)

    def ratio(self, local_gain: Array) -> float:
        """The mean over starts of `J(K, e0) / J_LQR(e0)`: every start counts alike."""
        costs = self._shared_costs(local_gain)
        return float(np.mean(costs / self._lqr))

    def ratio_of_means(self, local_gain: Array) -> float:
        """`mean J(K) / mean J_LQR`, dominated by the far starts (an earlier prototype reported this one)."""
        return float(np.sum(self._shared_costs(local_gain)) / np.sum(self._lqr))

    def _shared_costs(self, local_gain: Array) -> Array:
        p = self.system.shared_cost(local_gain, self.dt)
        if not np.all(np.isfinite(p)):
            return np.full(len(self.e0), np.inf)
        return _costs(p, self.e0)

    def best_shared_gain(self, start: Iterable[float] = (0.5, 1.0)) -> tuple[float, float, float]:
        """`(k_q, k_p, ratio)` of the best gain of the form `u = -k_q e_q - k_p e_p`."""
        import scipy.optimize as sopt  # a third of the package's import time, for this search alone

        result = sopt.minimize(
            lambda k: self.ratio(shared_gain(*k)), np.asarray(list(start), float), method="Nelder-Mead",
            options={"xatol": 1e-6, "fatol": 1e-9, "maxiter": 2000},
        )
        return float(result.x[0]), float(result.x[1]), float(result.fun)
