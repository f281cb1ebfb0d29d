"""Local critic and actor of each agent (the paper's Section IV, its errata mended as the README lists), vectorised over agents.

Each agent `i` holds critic weights `W_c,i` and actor weights `W_a,i` over a quadratic basis `phi(e_i)`.
The actor is eq. 9: `u_i = -1/2 R_ii^-1 B' grad_phi(e_i)' W_a,i` with `B = [0; I2]`. Rows are agents.
A basis supplies what the learning step (`controllers.learning`) needs, each a few batched expressions
over agents: the policy, the features with the critic regressor `sigma = grad_phi(e) edot`, the entries
of `D_j = grad_phi_p grad_phi_p'`, and the products of one step (the mixed `D` with the actor weights,
`sigma` with the critic's, `|sigma|^2`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from controllers.errors import UnknownNameError
from controllers.graph import Array

# The admissible initial policy: u = -0.5 e_q - 1.0 e_p in the 3-term basis.
INITIAL_WEIGHTS = (1.5, 1.0, 1.0)


class Basis(Protocol):
    """Quadratic features of the 4-vector local error `(e_qx, e_qy, e_px, e_py)`; rows are agents.

    `weights` rows are `[W_c | W_a]` (critic, then actor, `size` each). Each method is a few batched
    expressions over agents: a training step on tiny arrays costs numpy calls, not arithmetic.
    """

    size: int

    def features(self, e: Array) -> Array: ...  # (N, F)

    def policy(self, e: Array, weights: Array) -> Array: ...  # (N, 2): -1/2 grad_phi_p(e)' W_a (R_ii = 1)

    def regressor(self, e: Array, p_rate: Array, u: Array) -> Array: ...
    # (N, 2F + 2): [phi | sigma | |e|^2 | |u|^2], sigma = grad_phi(e) edot with edot = [e_p; p_rate]

    def outer_terms(self, e: Array, regressor: Array) -> Array: ...
    # (N, T): per agent, the entries of D = grad_phi_p grad_phi_p' and, last, |u|^2 (both mixed over agents)

    def step_terms(self, regressor: Array, mixed: Array, weights: Array, units: Array) -> Array: ...
    # (N, 2F + 3): [w_ii sigma | D_mix W_a | r + sigma'W_c | sigma'W_c | 1 + |sigma|^2], from `mixed` =
    # [coupling . outer | effort . outer] (the cost r = q |e|^2 + (effort . |u|^2)) and `units` = [1, w_ii, q]

    def lift(self, weights3: Array) -> Array: ...  # 3-term weights -> (F,) weights of the same value


def _products_matrix(rows: int, outputs: list[list[tuple[int, float]]]) -> Array:
    """The (products, outputs) matrix summing numbered pair products into outputs, with their factors."""
    table = np.zeros((rows, len(outputs)))
    for out, terms in enumerate(outputs):
        for product, factor in terms:
            table[product, out] = factor
    return table


# Constant matrices of the isotropic basis: each step multiplies chosen column pairs of one stacked array
# (`take` twice, one product) and sums the products into the wanted terms with one matmul (`.dot`, which
# costs half of `@` on these tiny arrays). The regressor's stack is (e_q, e_p, p_rate, u): products qq, qp,
# pp, q.r, p.r, uu give [|e_q|^2, e_q.e_p, |e_p|^2 | 2 e_q.e_p, |e_p|^2 + e_q.p_rate, 2 e_p.p_rate | |e|^2 | |u|^2].
_LEFT = np.array([0, 1, 0, 1, 2, 3, 0, 1, 2, 3, 6, 7])
_RIGHT = np.array([0, 1, 2, 3, 2, 3, 4, 5, 4, 5, 6, 7])
_PRODUCTS_TO_TERMS = _products_matrix(12, [
    [(0, 1), (1, 1)], [(2, 1), (3, 1)], [(4, 1), (5, 1)], [(2, 2), (3, 2)], [(4, 1), (5, 1), (6, 1), (7, 1)],
    [(8, 2), (9, 2)], [(0, 1), (1, 1), (4, 1), (5, 1)], [(10, 1), (11, 1)],
])
# The step's stack: regressor [phi 0-2 | sigma 3-5 | |e|^2 6], coupled terms h 8-10, effort . |u|^2 23, weights
# [W_c 24-26 | W_a 27-29], one 30, w_ii 31, q 32. D(h) W_a = [0, h0 W_a1 + 2 h1 W_a2, 2 h1 W_a1 + 4 h2 W_a2]
# (D held as the features).
_STEP_LEFT = np.array([3, 4, 5, 8, 9, 9, 10, 6, 23, 3, 4, 5, 30, 3, 4, 5])
_STEP_RIGHT = np.array([31, 31, 31, 28, 29, 28, 29, 32, 30, 24, 25, 26, 30, 3, 4, 5])
_STEP_TERMS = _products_matrix(16, [
    [(0, 1)], [(1, 1)], [(2, 1)],  # w_ii sigma
    [], [(3, 1), (4, 2)], [(5, 2), (6, 4)],  # D_mix W_a
    [(7, 1), (8, 1), (9, 1), (10, 1), (11, 1)], [(9, 1), (10, 1), (11, 1)], [(12, 1), (13, 1), (14, 1), (15, 1)],
])
_POLICY_PICK = np.array([[0, 0, 0, 0]] * 4 + [[0.5, 0.5, 0, 0], [0, 0, 1, 1]])  # rows -> [W_a1/2, W_a1/2, W_a2, W_a2]
_POLICY_SUM = -np.vstack([np.eye(2), np.eye(2)])


class IsotropicBasis:
    """`phi(e) = [|e_q|^2, e_q.e_p, |e_p|^2]`: exactly the x-y symmetric quadratics `P2 (x) I2`.

    Jacobian rows `[2 e_q', 0]`, `[e_p', e_q']`, `[0, 2 e_p']`; so `u = -(W_2/2) e_q - W_3 e_p` and
    `D = [[0, 0, 0], [0, |e_q|^2, 2 e_q.e_p], [0, 2 e_q.e_p, 4 |e_p|^2]]`, held as the features.
    """

    size = 3

    def features(self, e: Array) -> Array:
        zero = np.zeros((e.shape[0], 2))
        return self.regressor(e, zero, zero)[:, :3]

    def policy(self, e: Array, weights: Array) -> Array:
        return (e * weights.dot(_POLICY_PICK)).dot(_POLICY_SUM)

    def regressor(self, e: Array, p_rate: Array, u: Array) -> Array:
        stack = np.concatenate((e, p_rate, u), 1)
        return (stack.take(_LEFT, 1) * stack.take(_RIGHT, 1)).dot(_PRODUCTS_TO_TERMS)

    def outer_terms(self, e: Array, regressor: Array) -> Array:
        return regressor  # its first three columns are D's entries, its last |u|^2; the step reads only those

    def step_terms(self, regressor: Array, mixed: Array, weights: Array, units: Array) -> Array:
        stack = np.concatenate((regressor, mixed, weights, units), 1)
        return (stack.take(_STEP_LEFT, 1) * stack.take(_STEP_RIGHT, 1)).dot(_STEP_TERMS)

    def lift(self, weights3: Array) -> Array:
        return np.asarray(weights3, dtype=float)


class MonomialBasis:
    """The ten monomials `e_k e_l`, k <= l: more general, but learns spurious x-y coupling."""

    size = 10
    _pairs = np.array([(j, k) for j in range(4) for k in range(j, 4)])

    def features(self, e: Array) -> Array:
        return e[:, self._pairs[:, 0]] * e[:, self._pairs[:, 1]]

    def jacobian(self, e: Array) -> Array:
        jac = np.zeros((e.shape[0], self.size, 4))
        rows = np.arange(self.size)
        jac[:, rows, self._pairs[:, 0]] += e[:, self._pairs[:, 1]]
        jac[:, rows, self._pairs[:, 1]] += e[:, self._pairs[:, 0]]
        return jac

    def policy(self, e: Array, weights: Array) -> Array:
        return -0.5 * np.einsum("nfk,nf->nk", self.jacobian(e)[:, :, 2:], weights[:, self.size :])

    def regressor(self, e: Array, p_rate: Array, u: Array) -> Array:
        edot = np.concatenate([e[:, 2:], p_rate], axis=1)
        sigma = np.einsum("nfk,nk->nf", self.jacobian(e), edot)
        return np.column_stack([self.features(e), sigma, np.einsum("nk,nk->n", e, e), np.einsum("nk,nk->n", u, u)])

    def outer_terms(self, e: Array, regressor: Array) -> Array:
        jp = self.jacobian(e)[:, :, 2:]
        return np.column_stack([np.einsum("nfk,ngk->nfg", jp, jp).reshape(e.shape[0], -1), regressor[:, -1]])

    def step_terms(self, regressor: Array, mixed: Array, weights: Array, units: Array) -> Array:
        f = self.size
        sigma, critic, actor = regressor[:, f : 2 * f], weights[:, :f], weights[:, f:]
        sigma_w = np.einsum("nf,nf->n", sigma, critic)
        push = np.einsum("nfg,ng->nf", mixed[:, : f * f].reshape(-1, f, f), actor)
        cost = units[:, 2] * regressor[:, 2 * f] + mixed[:, -1]
        return np.column_stack([units[:, 1:2] * sigma, push, cost + sigma_w, sigma_w, 1.0 + np.einsum("nf,nf->n", sigma, sigma)])

    def lift(self, weights3: Array) -> Array:
        wq, wqp, wp = np.asarray(weights3, dtype=float)
        table = {(0, 0): wq, (1, 1): wq, (0, 2): wqp, (1, 3): wqp, (2, 2): wp, (3, 3): wp}
        return np.array([table.get((int(j), int(k)), 0.0) for j, k in self._pairs])


BASES: dict[str, type] = {"isotropic3": IsotropicBasis, "monomial10": MonomialBasis}


def make_basis(name: str) -> Basis:
    if name not in BASES:
        raise UnknownNameError("basis", name, sorted(BASES))
    return BASES[name]()


def gain_matrix(basis: Basis, actor_weights: Array, r_self: float = 1.0) -> Array:
    """The 2x4 linear gain `K` of one agent's actor (`u = -K e`); the policy is linear in `e`."""
    rows = np.tile(np.concatenate([np.zeros(basis.size), actor_weights]), (4, 1))
    return -basis.policy(np.eye(4), rows).T / r_self


def equivalent_gains(gain: Array) -> tuple[float, float]:
    """`(k_q, k_p)` of `u = -k_q e_q - k_p e_p` (exact for the isotropic basis: `W_a2/2`, `W_a3`)."""
    return float(np.trace(gain[:, :2]) / 2), float(np.trace(gain[:, 2:]) / 2)
