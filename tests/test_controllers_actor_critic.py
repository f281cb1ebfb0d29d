"""The bases and the learning step against a per-agent transcription of the update law."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.actor_critic import gain_matrix, isotropic_basis, monomial_basis
from controllers.learning import ConsensusStep, CostWeights, GraphTerms, StepGains, policy_actions, stage_cost

RNG = np.random.default_rng(5)


def _jacobian3(e: np.ndarray) -> np.ndarray:
    """The 3x4 Jacobian of [|e_q|^2, e_q.e_p, |e_p|^2]: rows [2 e_q', 0], [e_p', e_q'], [0, 2 e_p']."""
    q, p = e[:2], e[2:]
    return np.array([np.r_[2 * q, 0, 0], np.r_[p, q], np.r_[0, 0, 2 * p]])


def _jacobian10(e: np.ndarray) -> np.ndarray:
    """The 10x4 Jacobian of the monomials e_j e_k, j <= k: row (j, k) is e_k at column j plus e_j at column k."""
    jac = []
    for j in range(4):
        for k in range(j, 4):
            row = np.zeros(4)
            row[j] += e[k]
            row[k] += e[j]
            jac.append(row)
    return np.array(jac)


def test_the_bases_are_their_features_and_agree_with_each_other() -> None:
    iso, mono = isotropic_basis(), monomial_basis()
    e, actor = RNG.normal(size=(5, 4)), RNG.normal(size=(5, 3))
    b = np.vstack([np.zeros((2, 2)), np.eye(2)])
    q, p = e[:, :2], e[:, 2:]
    assert np.allclose(iso.features(e), np.column_stack([(q * q).sum(1), (q * p).sum(1), (p * p).sum(1)]))
    assert np.allclose(mono.features(e), [[e[n, j] * e[n, k] for j in range(4) for k in range(j, 4)] for n in range(5)])
    for i in range(5):
        assert np.allclose(iso.policy(e, np.hstack([actor, actor]))[i], -0.5 * b.T @ _jacobian3(e[i]).T @ actor[i])
    lifted = np.array([mono.lift(w) for w in actor])
    assert np.allclose(mono.features(e) @ lifted[0], iso.features(e) @ actor[0])  # the same value function ...
    assert np.allclose(mono.policy(e, np.hstack([lifted, lifted])), iso.policy(e, np.hstack([actor, actor])))  # ... and actor
    assert np.allclose(gain_matrix(mono, lifted[0]), gain_matrix(iso, actor[0]))


@pytest.mark.parametrize("basis", [isotropic_basis(), monomial_basis()], ids=["isotropic3", "monomial10"])
def test_the_step_is_the_recipe_per_agent(basis) -> None:
    """ConsensusStep (policy, local step, gossip) and stage_cost against the update law of docs/controller.md, written out
    agent by agent."""
    n, f = 4, basis.size
    adjacency = np.array([[0, 1, 1, 0], [1, 0, 0, 0], [1, 0, 0, 1], [0, 0, 1, 0]], dtype=float)
    cost_weights = CostWeights(q_weight=1.7, r_self=1.3, r_neighbour=0.4)
    terms = GraphTerms.of(adjacency, np.array([1.0, 0, 0, 0]), "metropolis_hastings", cost_weights)
    gains = StepGains.at_episode(3, 0.1, critic_rate=2.0, actor_rate=0.5, actor_pull=0.7, rate_decay=0.05)
    weights = np.hstack([np.array([basis.lift(w) for w in RNG.uniform(0.5, 1.5, (n, 3))])] * 2)
    weights += 0.01 * RNG.normal(size=weights.shape)
    e, rate = RNG.normal(size=(n, 4)), RNG.normal(size=(n, 2))
    step = ConsensusStep(basis, n, cost_weights.r_self)
    step.use(terms)
    step.at(gains)
    step.weights = weights
    u = step.policy(e)
    assert np.allclose(u, policy_actions(basis, weights, e, cost_weights.r_self), rtol=1e-13, atol=1e-15)
    cost = stage_cost(e, u, terms)
    step.update(e, u, rate)
    got = step.local
    assert np.allclose(step.weights, terms.consensus @ got, rtol=1e-13, atol=1e-15)  # the gossip (eq. 15)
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
    return _jacobian3(e) if basis.size == 3 else _jacobian10(e)
