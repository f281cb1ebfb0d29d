"""The vectorised bases and the learning step against a per-agent transcription of the update law."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.actor_critic import IsotropicBasis, MonomialBasis, gain_matrix
from controllers.learning import CostWeights, GraphTerms, StepGains, local_update, policy_actions, stage_cost

RNG = np.random.default_rng(5)


def _jacobian3(e: np.ndarray) -> np.ndarray:
    """The 3x4 Jacobian of [|e_q|^2, e_q.e_p, |e_p|^2]: rows [2 e_q', 0], [e_p', e_q'], [0, 2 e_p']."""
    q, p = e[:2], e[2:]
    return np.array([np.r_[2 * q, 0, 0], np.r_[p, q], np.r_[0, 0, 2 * p]])


def test_isotropic_basis_matches_its_jacobian_and_the_monomials() -> None:
    iso, mono = IsotropicBasis(), MonomialBasis()
    e, rate, u, actor = RNG.normal(size=(5, 4)), RNG.normal(size=(5, 2)), RNG.normal(size=(5, 2)), RNG.normal(size=(5, 3))
    phi, sigma = np.split(iso.regressor(e, rate, u)[:, :6], 2, axis=1)
    b = np.vstack([np.zeros((2, 2)), np.eye(2)])
    for i in range(5):
        jac = _jacobian3(e[i])
        assert np.allclose(sigma[i], jac @ np.r_[e[i, 2:], rate[i]])
        assert np.allclose(iso.policy(e, np.hstack([actor, actor]))[i], -0.5 * b.T @ jac.T @ actor[i])
    assert np.allclose(phi, iso.features(e))
    lifted = np.array([mono.lift(w) for w in actor])
    assert np.allclose(mono.policy(e, np.hstack([lifted, lifted])), iso.policy(e, np.hstack([actor, actor])))
    mono_phi, mono_sigma = np.split(mono.regressor(e, rate, u)[:, :20], 2, axis=1)
    assert np.allclose(mono_phi @ mono.lift(actor[0]), phi @ actor[0])  # the same value function ...
    assert np.allclose(mono_sigma @ mono.lift(actor[0]), sigma @ actor[0])  # ... and the same rate of it
    assert np.allclose(gain_matrix(mono, lifted[0]), gain_matrix(iso, actor[0]))


@pytest.mark.parametrize("basis", [IsotropicBasis(), MonomialBasis()], ids=["isotropic3", "monomial10"])
def test_local_update_is_the_recipe_per_agent(basis) -> None:
    """local_update and stage_cost against the README's update law, written out agent by agent."""
    n, f = 4, basis.size
    adjacency = np.array([[0, 1, 1, 0], [1, 0, 0, 0], [1, 0, 0, 1], [0, 0, 1, 0]], dtype=float)
    cost_weights = CostWeights(q_weight=1.7, r_self=1.3, r_neighbour=0.4)
    terms = GraphTerms.of(adjacency, np.array([1.0, 0, 0, 0]), "metropolis_hastings", cost_weights)
    gains = StepGains.at_episode(3, 0.1, critic_rate=2.0, actor_rate=0.5, actor_pull=0.7, rate_decay=0.05)
    weights = np.hstack([np.array([basis.lift(w) for w in RNG.uniform(0.5, 1.5, (n, 3))])] * 2)
    weights += 0.01 * RNG.normal(size=weights.shape)
    e, rate = RNG.normal(size=(n, 4)), RNG.normal(size=(n, 2))
    u = policy_actions(basis, weights, e, cost_weights.r_self)
    cost = stage_cost(e, u, terms)
    got = local_update(basis, weights, e, u, rate, terms, gains)
    b = np.vstack([np.zeros((2, 2)), np.eye(2)])
    jac = [_jacobian(basis, e[i]) for i in range(n)]
    w = terms.consensus
    g_c, g_a = gains.critic, gains.actor
    for i in range(n):
        critic, actor = weights[i, :f], weights[i, f:]
        assert np.allclose(u[i], -0.5 / cost_weights.r_self * b.T @ jac[i].T @ actor)
        r = (cost_weights.q_weight * e[i] @ e[i] + cost_weights.r_self * u[i] @ u[i]
             + cost_weights.r_neighbour * sum(adjacency[i, j] * u[j] @ u[j] for j in range(n)))
        assert cost[i] == pytest.approx(r, rel=1e-13)
        sigma = jac[i] @ np.r_[e[i, 2:], rate[i]]
        delta = r + critic @ sigma
        want_c = critic - g_c * w[i, i] * sigma * delta / (1 + sigma @ sigma)
        m = sigma / (1 + sigma @ sigma) ** 2
        d = [jac[j] @ b @ b.T @ jac[j].T for j in range(n)]
        mix = w[i, i] * d[i] / cost_weights.r_self + sum(
            w[i, j] * adjacency[i, j] * cost_weights.r_neighbour / cost_weights.r_self**2 * d[j] for j in range(n))
        want_a = actor - g_a * (gains.pull * (actor - critic) - 0.25 * mix @ actor * (m @ critic))
        assert np.allclose(got[i], np.r_[want_c, want_a], rtol=1e-12, atol=1e-14)


def _jacobian(basis, e: np.ndarray) -> np.ndarray:
    return _jacobian3(e) if isinstance(basis, IsotropicBasis) else basis.jacobian(e[None])[0]
