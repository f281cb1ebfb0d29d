"""Local critic and actor of each agent (the paper's Section IV, errata mended: docs/controller.md), vectorised over agents.

Each agent `i` holds critic weights `W_c,i` and actor weights `W_a,i` over a quadratic basis `phi(e_i)`.
The actor is eq. 9: `u_i = -1/2 R_ii^-1 B' grad_phi(e_i)' W_a,i` with `B = [0; I2]`. Rows are agents.
A basis is declared by its forms (`phi_f(e) = e' Q_f e`): everything the learning step needs of it, the
critic regressor `sigma = grad_phi(e) edot` and `D_j = grad_phi_p grad_phi_p'`, is a bilinear function of
the errors, rates and weights that `controllers.learning` tabulates from the forms once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from controllers.errors import UnknownNameError
from controllers.graph import Array

# The admissible initial policy: u = -0.5 e_q - 1.0 e_p in the 3-term basis.
INITIAL_WEIGHTS = (1.5, 1.0, 1.0)


class Basis(Protocol):
    """Quadratic features `phi_f(e) = e' Q_f e` of the 4-vector local error `(e_qx, e_qy, e_px, e_py)`.

    A basis is its symmetric forms `Q_f`: the features, the actor (eq. 9), the critic's regressor and the
    actor step's `D` all follow from them (`controllers.learning` makes its step's tables from `forms`).
    `weights` rows are `[W_c | W_a]` (critic, then actor, `size` each); rows are agents.
    """

    size: int
    forms: Array  # (size, 4, 4) the symmetric Q_f

    def features(self, e: Array) -> Array: ...  # (N, F)

    def policy(self, e: Array, weights: Array) -> Array: ...  # (N, 2): -1/2 B' grad_phi(e)' W_a (R_ii = 1)

    def lift(self, weights3: Array) -> Array: ...  # 3-term weights -> (F,) weights of the same value


class QuadraticBasis:
    """The features `phi_f(e) = e' Q_f e` of the forms `forms`; `lifting` (F, 3) maps the isotropic basis's
    weights onto the weights of the same value function."""

    def __init__(self, forms: Array | list[Array], lifting: Array) -> None:
        self.forms = np.asarray(forms, dtype=float)
        self.size = len(self.forms)
        self._lifting = np.asarray(lifting, dtype=float)
        self._velocity_rows = self.forms[:, 2:, :]  # (Q_f e)_p: grad_phi_f,p / 2 = B' Q_f e

    def features(self, e: Array) -> Array:
        return np.einsum("nj,fjk,nk->nf", e, self.forms, e)

    def policy(self, e: Array, weights: Array) -> Array:
        return -np.einsum("nf,fmk,nk->nm", weights[:, self.size:], self._velocity_rows, e)

    def lift(self, weights3: Array) -> Array:
        return self._lifting @ np.asarray(weights3, dtype=float)


def _form(*entries: tuple[int, int, float]) -> Array:
    """The symmetric Q with `e' Q e = sum c e_j e_k` over the entries `(j, k, c)`."""
    q = np.zeros((4, 4))
    for j, k, c in entries:
        q[j, k] += c / 2
        q[k, j] += c / 2
    return q


def isotropic_basis() -> QuadraticBasis:
    """`phi(e) = [|e_q|^2, e_q.e_p, |e_p|^2]`: exactly the x-y symmetric quadratics `P2 (x) I2`, so
    `u = -(W_2/2) e_q - W_3 e_p`."""
    return QuadraticBasis(
        [_form((0, 0, 1), (1, 1, 1)), _form((0, 2, 1), (1, 3, 1)), _form((2, 2, 1), (3, 3, 1))], np.eye(3)
    )


def monomial_basis() -> QuadraticBasis:
    """The ten monomials `e_j e_k`, j <= k: more general, but learns spurious x-y coupling."""
    pairs = [(j, k) for j in range(4) for k in range(j, 4)]
    lifting = np.zeros((len(pairs), 3))
    for row, column in (((0, 0), 0), ((1, 1), 0), ((0, 2), 1), ((1, 3), 1), ((2, 2), 2), ((3, 3), 2)):
        lifting[pairs.index(row), column] = 1.0
    return QuadraticBasis([_form((j, k, 1)) for j, k in pairs], lifting)


BASES: dict[str, Callable[[], QuadraticBasis]] = {"isotropic3": isotropic_basis, "monomial10": monomial_basis}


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
