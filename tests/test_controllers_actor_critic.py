"""The vectorised bases and the local step against a per-agent transcription of the update law."""

from __future__ import annotations

import numpy as np

from controllers.actor_critic import IsotropicBasis, MonomialBasis, gain_matrix, local_step, pull_matrix

RNG = np.random.default_rng(5)


def _jacobian3(e: np.ndarray) -> np.ndarray:
    """The 3x4 Jacobian of [|e_q|^2, e_q.e_p, |e_p|^2]: rows [2 e_q', 0], [e_p', e_q'], [0, 2 e_p']."""
    q, p = e[:2], e[2:]
    return np.array([np.r_[2 * q, 0, 0], np.r_[p, q], np.r_[0, 0, 2 * p]])


def test_isotropic_basis_matches_its_jacobian_and_the_monomials() -> None:
    iso, mono = IsotropicBasis(), MonomialBasis()
    e, rate, actor = RNG.normal(size=(5, 4)), RNG.normal(size=(5, 2)), RNG.normal(size=(5, 3))
    phi, sigma = iso.regressor(e, rate)
    b = np.vstack([np.zeros((2, 2)), np.eye(2)])
    for i in range(5):
        jac = _jacobian3(e[i])
        assert np.allclose(sigma[i], jac @ np.r_[e[i, 2:], rate[i]])
        assert np.allclose(iso.policy(e, actor)[i], -0.5 * b.T @ jac.T @ actor[i])
        d = jac @ b @ b.T @ jac.T  # D_i with R = 1
        assert np.allclose(iso.apply_outer(iso.outer_terms(e, phi), actor)[i], d @ actor[i])
    assert np.allclose(phi, iso.features(e))
    lifted = np.array([mono.lift(w) for w in actor])
    assert np.allclose(mono.policy(e, lifted), iso.policy(e, actor))
    assert np.allclose(mono.features(e) @ mono.lift(actor[0]), phi @ actor[0])  # the same value function
    assert np.allclose(gain_matrix(mono, lifted[0]), gain_matrix(iso, actor[0]))


def test_local_step_is_the_recipe_per_agent() -> None:
    n, f = 4, 3
    weights, sigma, push = RNG.normal(size=(n, 2 * f)), RNG.normal(size=(n, f)), RNG.normal(size=(n, f))
    cost, w_ii, g_c, g_a, pull = RNG.uniform(0, 2, n), RNG.uniform(0.2, 1, n), 0.15, 0.04, 0.7
    critic, actor = weights[:, :f], weights[:, f:]
    sigma_w = (sigma * critic).sum(1)
    norm = 1 + (sigma * sigma).sum(1)
    got = local_step(weights, pull_matrix(f, g_a * pull), sigma, cost + sigma_w, sigma_w, norm, push,
                     g_c * w_ii, np.full(n, g_a))
    for i in range(n):
        delta = cost[i] + critic[i] @ sigma[i]
        want_c = critic[i] - g_c * w_ii[i] * sigma[i] * delta / (1 + sigma[i] @ sigma[i])
        m = sigma[i] / (1 + sigma[i] @ sigma[i]) ** 2
        want_a = actor[i] - g_a * (pull * (actor[i] - critic[i]) - 0.25 * push[i] * (m @ critic[i]))
        assert np.allclose(got[i], np.r_[want_c, want_a], rtol=1e-13, atol=1e-15)
