"""The centralised optimum: LQR on the global error system, and the quadratic cost of any shared local gain.

The stacked local errors obey `edot = A_g e + B_g u` with `A_g = I_N (x) [[0, I2], [0, 0]]` and
`B_g = M (x) [0; I2]`, `M = L + B` (the reference acceleration is a disturbance that does not change the
cost comparison). The cost integrand summed over agents is `e'e + u' R_g u`, `R_g = diag(R_ii + R_ij d_j) (x) I2`.
A shared local gain `K` (2x4) applies `u_i = -K e_i` on every robot. Costs from an initial error `e0` are
`e0' P e0`; the sampled (10 Hz) version holds `u` over each step and charges `dt (e'Qe + u'Ru)` per step.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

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

    def discretised(self, dt: float) -> tuple[Array, Array]:
        """Zero-order-hold `(A_d, B_d)` at step `dt`, computed once per `dt` (a gain search asks for it at every cost)."""
        if dt not in self._held:
            n, m = self.B.shape
            block = np.zeros((n + m, n + m))
            block[:n, :n], block[:n, n:] = self.A * dt, self.B * dt
            exp = sla.expm(block)
            self._held[dt] = exp[:n, :n], exp[:n, n:]
        return self._held[dt]

    def global_gain(self, local_gain: Array) -> Array:
        return np.kron(np.eye(self.agents), local_gain)

    def lqr(self, dt: float | None = None) -> tuple[Array, Array]:
        """The centralised optimum `(K, P)`: continuous if `dt` is None, else sampled at `dt`."""
        if dt is None:
            p = sla.solve_continuous_are(self.A, self.B, self.Q, self.R)
            return np.linalg.solve(self.R, self.B.T @ p), p
        ad, bd = self.discretised(dt)
        p = sla.solve_discrete_are(ad, bd, self.Q * dt, self.R * dt)
        return np.linalg.solve(self.R * dt + bd.T @ p @ bd, bd.T @ p @ ad), p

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
        if dt is None:
            return sla.solve_continuous_lyapunov(acl.T, -stage)
        return sla.solve_discrete_lyapunov(acl.T, stage * dt)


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
