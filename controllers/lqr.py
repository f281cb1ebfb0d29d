"""The centralised optimum: LQR on the global error system, and the quadratic cost of any shared local gain.

The stacked local errors obey `edot = A_g e + B_g u` with `A_g = I_N (x) [[0, I2], [0, 0]]` and
`B_g = M (x) [0; I2]`, `M = L + B` (the reference acceleration is a disturbance that does not change the
cost comparison). The cost integrand summed over agents is `e'e + u' R_g u`, `R_g = diag(R_ii + R_ij d_j) (x) I2`.
A shared local gain `K` (2x4) applies `u_i = -K e_i` on every robot. Costs from an initial error `e0` are
`e0' P e0`; the sampled (10 Hz) version holds `u` over each step and charges `dt (e'Qe + u'Ru)` per step.

numpy only (scipy.linalg is a third of `train`'s import time): a shared gain's Lyapunov equation is solved
in the eigenbasis of the symmetric `M`, where its closed loop is block diagonal; the Riccati equation by a
few Newton steps (Kleinman's, Hewer's for the sampled cost), each a Lyapunov equation in its Kronecker form,
one linear solve of (4N)^2 unknowns (the error systems are of a handful of robots); the zero-order hold is
exact in closed form (`A` is nilpotent).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from controllers.graph import Array, pinned_laplacian


def shared_gain(k_q: float, k_p: float) -> Array:
    """The 2x4 gain of `u = -k_q e_q - k_p e_p`."""
    return np.hstack([k_q * np.eye(2), k_p * np.eye(2)])


@dataclass(frozen=True)
class ErrorSystem:
    """The global error system of one graph, with its quadratic cost weights."""

    A: Array
    B: Array
    Q: Array
    R: Array
    _held: dict[float, tuple[Array, Array]] = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def from_graph(
        cls, adjacency: Array, pinning: Array, r_self: float = 1.0, r_neighbour: float = 0.3, q_weight: float = 1.0
    ) -> ErrorSystem:
        n = adjacency.shape[0]
        m = pinned_laplacian(adjacency, pinning)
        a_local = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 4))]])
        b_local = np.vstack([np.zeros((2, 2)), np.eye(2)])
        r_diag = r_self + r_neighbour * adjacency.sum(axis=0)
        return cls(
            A=np.kron(np.eye(n), a_local),
            B=np.kron(m, b_local),
            Q=q_weight * np.eye(4 * n),
            R=np.kron(np.diag(r_diag), np.eye(2)),
        )

    @property
    def agents(self) -> int:
        return self.A.shape[0] // 4

    @property
    def laplacian(self) -> Array:
        """`M`, read back from `B = M (x) [0; I2]` (every fourth row's every second entry)."""
        return self.B[2::4, ::2]

    def discretised(self, dt: float) -> tuple[Array, Array]:
        """Zero-order-hold `(A_d, B_d)` at step `dt`, computed once per `dt` (a gain search asks for it at every cost):
        `A` of double integrators squares to zero, so `A_d = I + A dt` and `B_d = (I dt + A dt^2 / 2) B` exactly."""
        if dt not in self._held:
            self._held[dt] = np.eye(len(self.A)) + self.A * dt, (dt * self.B + 0.5 * dt * dt * self.A @ self.B)
        return self._held[dt]

    def global_gain(self, local_gain: Array) -> Array:
        return np.kron(np.eye(self.agents), local_gain)

    def lqr(self, dt: float | None = None) -> tuple[Array, Array]:
        """The centralised optimum `(K, P)`: continuous if `dt` is None, else sampled at `dt`.

        Newton's method on the Riccati equation: the cost `P` of the current gain, then the gain optimal for that
        cost, from a stabilising start (it converges quadratically and stays stabilising). The start cancels the
        graph: `B = M (x) [0; I2]`, so `K = M^-1 (x) [k_q I, k_p I]` gives every robot the same closed loop, stable
        for any `k_q, k_p > 0` in continuous time and dead-beat (`k_q = 1/dt^2, k_p = 1.5/dt`) when sampled."""
        spread = np.linalg.inv(self.laplacian)
        if dt is None:
            a, b, q, r, k = self.A, self.B, self.Q, self.R, np.kron(spread, shared_gain(1.0, 1.0))
        else:
            (a, b), q, r = self.discretised(dt), self.Q * dt, self.R * dt
            k = np.kron(spread, shared_gain(1.0 / dt**2, 1.5 / dt))
        p = np.zeros_like(a)
        for _ in range(_NEWTON_STEPS):
            cost = _lyapunov(a - b @ k, q + k.T @ r @ k, dt is not None)
            k = np.linalg.solve(r, b.T @ cost) if dt is None else np.linalg.solve(r + b.T @ cost @ b, b.T @ cost @ a)
            if np.abs(cost - p).max() <= 1e-13 * np.abs(cost).max():
                break
            p = cost
        return k, cost

    def closed_loop(self, local_gain: Array, dt: float | None = None) -> Array:
        return self._closed(self.global_gain(local_gain), dt)

    def _closed(self, k: Array, dt: float | None) -> Array:
        if dt is None:
            return self.A - self.B @ k
        ad, bd = self.discretised(dt)
        return ad - bd @ k

    def is_stable(self, local_gain: Array, dt: float | None = None) -> bool:
        return _stable(self.closed_loop(local_gain, dt), dt)

    def shared_cost(self, local_gain: Array, dt: float | None = None) -> Array:
        """Cost matrix `P` of the shared gain (all `inf` if the closed loop is unstable)."""
        k = self.global_gain(local_gain)
        acl = self._closed(k, dt)
        if not _stable(acl, dt):
            return np.full(self.A.shape, np.inf)
        stage = self.Q + k.T @ self.R @ k
        return _shared_lyapunov(acl, stage if dt is None else stage * dt, dt is not None, self.laplacian)


_NEWTON_STEPS = 50  # Newton on the Riccati equation takes about ten from the dead-beat start


def _shared_lyapunov(closed_loop: Array, stage: Array, sampled: bool, laplacian: Array) -> Array:
    """`_lyapunov` of a shared gain's closed loop `I (x) A_l - M (x) B_l K`, in the eigenbasis `U (x) I4` of the
    symmetric `M` where it is block diagonal: one 16 x 16 solve per pair of blocks (`F_i' P_ij + P_ij F_j = -S_ij`,
    or `F_i' P_ij F_j - P_ij = -S_ij`), all in one batched call, instead of one (4N)^2 x (4N)^2 solve."""
    n = len(laplacian)
    basis = np.kron(np.linalg.eigh(laplacian)[1], np.eye(4))
    blocks = (basis.T @ closed_loop @ basis).reshape(n, 4, n, 4).diagonal(axis1=0, axis2=2).transpose(2, 0, 1)  # F_i
    eye = np.eye(4)
    if sampled:  # kron(F_j', F_i') - I
        operator = np.einsum("jca,idb->ijabcd", blocks, blocks).reshape(n, n, 16, 16) - np.eye(16)
    else:  # kron(I, F_i') + kron(F_j', I)
        operator = (np.einsum("ac,idb->iabcd", eye, blocks)[:, None] + np.einsum("jca,bd->jabcd", blocks, eye)[None]
                    ).reshape(n, n, 16, 16)
    rhs = -(basis.T @ stage @ basis).reshape(n, 4, n, 4).transpose(0, 2, 3, 1).reshape(n, n, 16, 1)  # column-major vec
    solved = np.linalg.solve(operator, rhs).reshape(n, n, 4, 4).transpose(0, 3, 1, 2).reshape(4 * n, 4 * n)
    p = basis @ solved @ basis.T
    return 0.5 * (p + p.T)


def _lyapunov(closed_loop: Array, stage: Array, sampled: bool) -> Array:
    """The cost matrix `P` of `closed_loop` with stage cost `stage`: `A'P + PA = -S`, or `A'PA - P = -S` sampled;
    one solve of the Kronecker form (column-major `vec(A'PB) = (B' (x) A') vec(P)`), made exactly symmetric."""
    n = len(closed_loop)
    at, eye = closed_loop.T, np.eye(n)
    operator = np.kron(at, at) - np.eye(n * n) if sampled else np.kron(eye, at) + np.kron(at, eye)
    p = np.linalg.solve(operator, -stage.reshape(-1, order="F")).reshape(n, n, order="F")
    return 0.5 * (p + p.T)


def _stable(closed_loop: Array, dt: float | None) -> bool:
    eig = np.linalg.eigvals(closed_loop)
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
