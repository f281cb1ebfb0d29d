"""The public learning step: driven tick by tick on a plain transcription of the model, it is one training episode."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from controllers.actor_critic import make_basis
from controllers.formation import local_errors
from controllers.graph import range_adjacency
from controllers.learning import ConsensusStep, GraphTerms, StepGains, stage_cost
from controllers.pretrained import load_pretrained
from controllers.scenarios import get_scenario, sample_initial_states
from controllers.training import TrainingConfig, train


def _one_episode_by_hand(config: TrainingConfig) -> tuple[np.ndarray, int]:
    """Episode 0 as a learner would run it: robots as double integrators in world coordinates, the graph from
    their positions, errors by eq. 3, and only the public functions of `controllers.learning`. Returns the
    weights and the number of different graphs met."""
    scenario, basis, dt = get_scenario(config.scenario), make_basis(config.basis), config.dt
    formation, reference = scenario.formation, scenario.reference()
    rng = np.random.default_rng(config.seed)
    q, p = sample_initial_states(rng, scenario, config.start_spread, config.start_speed, config.start_heading)
    freqs = np.asarray(config.excitation_frequencies)
    phases = rng.uniform(0.0, 2 * np.pi, (scenario.size, 2, freqs.size))
    step = ConsensusStep(basis, scenario.size, config.r_self)
    step.at(StepGains.at_episode(0, dt, config.critic_rate, config.actor_rate, config.actor_pull, config.rate_decay))
    step.weights = np.tile(basis.lift(np.array(config.initial_weights)), (scenario.size, 2))
    graphs = set()
    for k in range(config.episode_steps):
        t = k * dt
        adjacency = range_adjacency(q, formation.comm_range)
        graphs.add(adjacency.tobytes())
        terms = GraphTerms.of(adjacency, formation.pinning_array, config.weighting, config.cost)
        q0, p0, a0 = reference.at(t)
        e = local_errors(q, p, formation.offset_array, adjacency, terms.pinning, q0, p0)
        step.use(terms)
        u = step.policy(e)
        p_rate = terms.laplacian @ u - np.outer(terms.pinning, a0)
        step.update(e, u, p_rate)
        a = u + config.excitation_amplitude * np.sin(t * freqs + phases).sum(-1)
        q, p = q + p * dt + 0.5 * a * dt * dt, p + a * dt
    return step.weights, len(graphs)


@pytest.mark.parametrize("name, steps", [("two_robot_1m", 200), ("four_robot_sim", 300)])
def test_the_public_step_on_the_model_is_a_training_episode(name, steps) -> None:
    config = dataclasses.replace(load_pretrained(name).config, episodes=1, steps=steps)
    trained = train(config, track_cost=False)
    assert not trained.history.collisions.any()
    by_hand, graphs = _one_episode_by_hand(config)
    assert (graphs > 1) == (name == "four_robot_sim")  # four robots: the range graph changes on the way
    f = make_basis(config.basis).size
    assert np.abs(by_hand[:, :f] - trained.critic).max() < 1e-10
    assert np.abs(by_hand[:, f:] - trained.actor).max() < 1e-10
    assert np.abs(trained.actor - np.tile(config.initial_weights, (len(trained.actor), 1))).max() > 1e-3  # it learned


def test_stage_cost_is_eq_5() -> None:
    terms = GraphTerms.of(np.array([[0.0, 1, 0], [1, 0, 1], [0, 1, 0]]), np.array([1.0, 0, 0]),
                          cost=dataclasses.replace(TrainingConfig().cost, q_weight=2.0))
    e = np.array([[1.0, 0, 0, 0], [0, 1, 1, 0], [0, 0, 0, 0]])
    u = np.array([[1.0, 0], [0, 2], [3, 0]])
    # r_i = 2 |e_i|^2 + |u_i|^2 + 0.3 sum_j a_ij |u_j|^2
    assert stage_cost(e, u, terms).tolist() == pytest.approx([2 + 1 + 0.3 * 4, 4 + 4 + 0.3 * (1 + 9), 9 + 0.3 * 4])
