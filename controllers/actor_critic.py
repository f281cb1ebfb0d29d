"""Local critic and actor of each agent (the paper's Section IV, its errata mended as the README lists), vectorised over agents.

Each agent `i` holds critic weights `W_c,i` and actor weights `W_a,i` over a quadratic basis `phi(e_i)`.
The actor is eq. 9: `u_i = -1/2 R_ii^-1 B' grad_phi(e_i)' W_a,i` with `B = [0; I2]`. Rows are agents.
A basis supplies the four things the updates need, each as one batched expression over agents:
the policy, the critic regressor `sigma = grad_phi(e) edot`, the terms of `D_j = grad_phi_p grad_phi_p'`
and the product of a mix of such terms with the actor weights.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from controllers.errors import UnknownNameError
from controllers.graph import Array

# The admissible initial policy: u = -0.5 e_q - 1.0 e_p in the 3-term basis.
INITIAL_WEIGHTS = (1.5, 1.0, 1.0)


class Basis(Protocol):
    """Quadratic features of the 4-vector local error `(e_qx, e_qy, e_px, e_py)` (rows are agents)."""

    size: int

    def features(self, e: Array) -> Array: ...  # (N, F)

    def policy(self, e: Array, actor: Array) -> Array: ...  # (N, 2): -1/2 grad_phi_p(e)' W_a (R_ii = 1)

    def regressor(self, e: Array, p_rate: Array) -> tuple[Array, Array]: ...
    # (phi, sigma), each (N, F): features and grad_phi(e) edot, with edot = [e_p; p_rate]

    def outer_terms(self, e: Array, phi: Array) -> Array: ...  # (N, T): the entries of D = grad_phi_p grad_phi_p'

    def apply_outer(self, terms: Array, actor: Array) -> Array: ...  # (N, F): D(terms) W_a for mixed terms

    def lift(self, weights3: Array) -> Array: ...  # 3-term weights -> (F,) weights of the same value


# Constant matrices of the isotropic basis: each turns a batched product into the wanted terms in one matmul
# (`.dot`, which costs half of `@` on these tiny arrays). The regressor multiplies column pairs of
# (e_q, e_p, p_rate) into qq, qp, pp, q.r, p.r and combines them into
# [|e_q|^2, e_q.e_p, |e_p|^2 | 2 e_q.e_p, |e_p|^2 + e_q.p_rate, 2 e_p.p_rate].
_LEFT = np.array([0, 1, 0, 1, 2, 3, 0, 1, 2, 3])
_RIGHT = np.array([0, 1, 2, 3, 2, 3, 4, 5, 4, 5])
_PRODUCTS_TO_TERMS = np.zeros((10, 6))
for _out, _products, _w in ((0, (0, 1), 1), (1, (2, 3), 1), (2, (4, 5), 1), (3, (2, 3), 2), (4, (4, 5, 6, 7), 1), (5, (8, 9), 2)):
    _PRODUCTS_TO_TERMS[list(_products), _out] = _w
_OUTER_SPREAD = np.array([[1, 0, 0, 0], [0, 2, 2, 0], [0, 0, 0, 4]], dtype=float)  # h -> [h0, 2h1, 2h1, 4h2]
_ACTOR_PICK = np.array([[0, 0, 0, 0], [1, 0, 1, 0], [0, 1, 0, 1]], dtype=float)  # W -> [W1, W2, W1, W2]
_PUSH_GATHER = np.array([[0, 1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]], dtype=float)
_POLICY_PICK = np.array([[0, 0, 0, 0], [0.5, 0.5, 0, 0], [0, 0, 1, 1]])  # W -> [W1/2, W1/2, W2, W2]
_POLICY_SUM = -np.vstack([np.eye(2), np.eye(2)])


class IsotropicBasis:
    """`phi(e) = [|e_q|^2, e_q.e_p, |e_p|^2]`: exactly the x-y symmetric quadratics `P2 (x) I2`.

    Jacobian rows `[2 e_q', 0]`, `[e_p', e_q']`, `[0, 2 e_p']`; so `u = -(W_2/2) e_q - W_3 e_p` and
    `D = [[0, 0, 0], [0, |e_q|^2, 2 e_q.e_p], [0, 2 e_q.e_p, 4 |e_p|^2]]`, held as the features.
    """

    size = 3

    def features(self, e: Array) -> Array:
        return self.regressor(e, np.zeros((e.shape[0], 2)))[0]

    def policy(self, e: Array, actor: Array) -> Array:
        return (e * actor.dot(_POLICY_PICK)).dot(_POLICY_SUM)

    def regressor(self, e: Array, p_rate: Array) -> tuple[Array, Array]:
        terms = (e.take(_LEFT, 1) * np.concatenate([e, p_rate], axis=1).take(_RIGHT, 1)).dot(_PRODUCTS_TO_TERMS)
        return terms[:, :3], terms[:, 3:]

    def outer_terms(self, e: Array, phi: Array) -> Array:
        return phi

    def apply_outer(self, terms: Array, actor: Array) -> Array:
        return (terms.dot(_OUTER_SPREAD) * actor.dot(_ACTOR_PICK)).dot(_PUSH_GATHER)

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

    def policy(self, e: Array, actor: Array) -> Array:
        return -0.5 * np.einsum("nfk,nf->nk", self.jacobian(e)[:, :, 2:], actor)

    def regressor(self, e: Array, p_rate: Array) -> tuple[Array, Array]:
        edot = np.concatenate([e[:, 2:], p_rate], axis=1)
        return self.features(e), np.einsum("nfk,nk->nf", self.jacobian(e), edot)

    def outer_terms(self, e: Array, phi: Array) -> Array:
        jp = self.jacobian(e)[:, :, 2:]
        return np.einsum("nfk,ngk->nfg", jp, jp).reshape(e.shape[0], -1)

    def apply_outer(self, terms: Array, actor: Array) -> Array:
        return np.einsum("nfg,ng->nf", terms.reshape(-1, self.size, self.size), actor)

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
    return -basis.policy(np.eye(4), np.tile(actor_weights, (4, 1))).T / r_self


def equivalent_gains(gain: Array) -> tuple[float, float]:
    """`(k_q, k_p)` of `u = -k_q e_q - k_p e_p` (exact for the isotropic basis: `W_a2/2`, `W_a3`)."""
    return float(np.trace(gain[:, :2]) / 2), float(np.trace(gain[:, 2:]) / 2)


def pull_matrix(size: int, pull_gain: float) -> Array:
    """The linear part of one local step on rows `[W_c | W_a]`: `W_a -= pull_gain (W_a - W_c)`, `W_c` kept."""
    eye = np.eye(size)
    return np.block([[eye, pull_gain * eye], [np.zeros((size, size)), (1.0 - pull_gain) * eye]])


def local_step(
    weights: Array, pull: Array, sigma: Array, delta: Array, sigma_w: Array, norm: Array, push: Array,
    critic_gains: Array, actor_gains: Array,
) -> Array:
    """One critic and one actor step of every agent on rows `[W_c | W_a]` (before gossip).

    Critic, normalised LMS (eq. 16): `W_c,i -= g_c w_ii sigma_i delta_i / (1 + |sigma_i|^2)`, `critic_gains = g_c w_ii`.
    Actor, Vamvoudakis-Lewis: `W_a,i -= g_a [F2 (W_a,i - W_c,i) - 1/4 D_mix,i W_a,i (m_i' W_c,i)]` with
    `m_i = sigma_i / norm_i^2`, `norm_i = 1 + |sigma_i|^2`; `pull = pull_matrix(F, g_a F2)`
    is its linear part, `push = D_mix W_a`; `actor_gains = g_a` per agent.
    """
    inv = np.reciprocal(norm)
    critic_scale, actor_scale = critic_gains * delta * inv, actor_gains * sigma_w * inv * inv
    return weights.dot(pull) + np.concatenate([sigma * -critic_scale[:, None], push * (0.25 * actor_scale)[:, None]], axis=1)
