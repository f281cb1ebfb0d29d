"""Graph, consensus weights, formation error, references, scenarios, LQR."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from controllers.errors import ControllersError, UnknownNameError
from controllers.evaluation import error_system, scenario_comparison
from controllers.formation import local_errors
from controllers.graph import (
    MaxDegreeWeights,
    MetropolisHastingsWeights,
    consensus_weights,
    disagreement,
    effective_pinning,
    gossip,
    range_adjacency,
)
from controllers.lqr import ErrorSystem, shared_gain
from controllers.reference import LineThenCircle, PaperSinusoid, make_reference
from controllers.scenarios import get_scenario, ring_scenario


def _random_graph(rng: np.random.Generator, n: int) -> np.ndarray:
    return range_adjacency(rng.uniform(0, 6, (n, 2)), 3.0)


@pytest.mark.parametrize("rule", [MaxDegreeWeights(), MetropolisHastingsWeights()])
def test_weights_doubly_stochastic_and_gossip_reaches_the_average(rule) -> None:
    rng = np.random.default_rng(1)
    path = np.diag(np.ones(5), 1) + np.diag(np.ones(5), -1)  # connected 6-robot line
    for adjacency in [_random_graph(rng, 7) for _ in range(5)] + [path]:
        w = rule(adjacency)
        assert np.allclose(w.sum(0), 1) and np.allclose(w.sum(1), 1) and np.allclose(w, w.T)
        assert (w >= -1e-15).all() and np.all((w > 0) <= (adjacency + np.eye(len(w)) > 0))
    values = rng.normal(size=(6, 3))
    mixed = values
    for _ in range(400):
        mixed = gossip(mixed, rule(path))
        assert np.allclose(mixed.mean(0), values.mean(0))
    assert disagreement(mixed) < 1e-8


def test_max_degree_on_complete_graph_is_exact_average() -> None:
    w = MaxDegreeWeights()(np.ones((4, 4)) - np.eye(4))
    assert np.allclose(w, 0.25)


def test_range_graph_and_isolated_robots_are_pinned() -> None:
    q = np.array([[0.0, 0.0], [4.9, 0.0], [20.0, 0.0]])
    a = range_adjacency(q, 5.0)
    assert a.tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 0]]
    assert effective_pinning(a, np.array([1.0, 0, 0])).tolist() == [1, 0, 1]


def test_local_errors_hand_computed() -> None:
    q = np.array([[1.0, 2.0], [0.0, -0.5]])
    p = np.array([[0.1, 0.0], [0.3, 0.2]])
    offsets = np.array([[0.0, 0.0], [0.0, -1.0]])
    a = np.array([[0.0, 1.0], [1.0, 0.0]])
    e = local_errors(q, p, offsets, a, np.array([1.0, 0.0]), np.array([0.5, 0.5]), np.array([0.1, 0.1]))
    # robot 1: (xb1 - xb2) + (xb1 - x0), xb1 = (1, 2, .1, 0), xb2 = (0, .5, .3, .2), x0 = (.5, .5, .1, .1)
    assert np.allclose(e[0], [1.0 + 0.5, 1.5 + 1.5, -0.2 + 0.0, -0.2 - 0.1])
    assert np.allclose(e[1], [-1.0, -1.5, 0.2, 0.2])


def test_line_then_circle_is_continuous_in_position_and_velocity() -> None:
    ref = LineThenCircle()
    eps = 1e-9
    (qa, pa, aa), (qb, pb, ab) = ref.at(35.0 - eps), ref.at(35.0 + eps)
    assert np.allclose(qa, qb, atol=1e-8) and np.allclose(pa, pb, atol=1e-8)
    assert np.allclose(aa, 0) and np.isclose(np.linalg.norm(ab), 0.01)
    q, p, _ = ref.at(np.linspace(35, 50, 50))
    assert np.allclose(np.linalg.norm(q - [3.5, 1.0], axis=1), 1.0) and np.allclose(np.linalg.norm(p, axis=1), 0.1)
    # velocity is the derivative of position, acceleration of velocity (finite differences)
    t = np.array([10.0, 40.0])
    for r in (ref, PaperSinusoid()):
        _q0, p0, a0 = r.at(t)
        assert np.allclose((r.at(t + 1e-5)[0] - r.at(t - 1e-5)[0]) / 2e-5, p0, atol=1e-6)
        assert np.allclose((r.at(t + 1e-5)[1] - r.at(t - 1e-5)[1]) / 2e-5, a0, atol=1e-6)


def test_unknown_names_are_one_line_errors() -> None:
    for lookup in (get_scenario, make_reference, consensus_weights):
        with pytest.raises(UnknownNameError) as info:
            lookup("nope")
        assert isinstance(info.value, (ControllersError, ValueError)) and "\n" not in str(info.value)
    with pytest.raises(UnknownNameError) as unknown:
        get_scenario("x")
    assert "two_robot_1m" in str(unknown.value)


def test_paper_scenarios() -> None:
    two = get_scenario("two_robot_1m")
    assert two.starts == ((0.0, 0.0), (-1.0, -1.5)) and two.formation.offsets == ((0.0, 0.0), (0.0, -1.0))
    assert two.steps == 500 and two.formation.comm_range == 5.0 and two.formation.pinning == (1.0, 0.0)
    assert get_scenario("four_robot_sim").size == 4 and ring_scenario(16).size == 16


@pytest.mark.parametrize("dt", [None, 0.1])
def test_lqr_satisfies_riccati_and_beats_every_shared_gain(dt) -> None:
    a = np.ones((4, 4)) - np.eye(4)
    a[0, 3] = a[3, 0] = 0.0
    system = ErrorSystem.from_graph(a, np.array([1.0, 0, 0, 0]))
    k, p = system.lqr(dt)
    if dt is None:
        residual = system.A.T @ p + p @ system.A - p @ system.B @ np.linalg.solve(system.R, system.B.T @ p) + system.Q
    else:
        ad, bd = system.discretised(dt)
        residual = ad.T @ p @ ad - p - ad.T @ p @ bd @ k + system.Q * dt
        assert np.allclose(ad, sla.expm(system.A * dt))
    assert np.abs(residual).max() < 1e-8
    comparison = scenario_comparison(get_scenario("four_robot_sim"), "start", dt)
    k_q, k_p, best = comparison.best_shared_gain()
    assert 1.0 <= best < comparison.ratio(shared_gain(0.5, 1.0))
    assert comparison.ratio(shared_gain(k_q * 1.1, k_p)) >= best
    assert system.shared_cost(shared_gain(-1.0, 1.0), dt)[0, 0] == np.inf


@pytest.mark.parametrize("name", ["two_robot_1m", "four_robot_sim"])
def test_numpy_riccati_and_lyapunov_solutions_are_scipys(name) -> None:
    """lqr.py solves its equations in numpy (scipy.linalg is a third of `train`'s imports); scipy's solvers,
    imported here only, are the reference."""
    for graph in ("start", "formation"):
        system = error_system(get_scenario(name), graph)
        gain = shared_gain(0.83, 1.15)
        k_global = system.global_gain(gain)
        stage = system.Q + k_global.T @ system.R @ k_global
        for dt in (None, 0.1):
            if dt is None:
                lqr = sla.solve_continuous_are(system.A, system.B, system.Q, system.R)
                shared = sla.solve_continuous_lyapunov(system.closed_loop(gain).T, -stage)
            else:
                ad, bd = system.discretised(dt)
                lqr = sla.solve_discrete_are(ad, bd, system.Q * dt, system.R * dt)
                shared = sla.solve_discrete_lyapunov(system.closed_loop(gain, dt).T, stage * dt)
            assert np.abs(system.lqr(dt)[1] - lqr).max() < 1e-11 * np.abs(lqr).max()
            assert np.abs(system.shared_cost(gain, dt) - shared).max() < 1e-11 * np.abs(shared).max()


def test_initial_policy_cost_ratios_match_the_recipe() -> None:
    four = get_scenario("four_robot_sim")
    initial = shared_gain(0.5, 1.0)
    assert scenario_comparison(four, "start").ratio(initial) == pytest.approx(1.078, abs=0.01)
    assert scenario_comparison(four, "formation").ratio(initial) == pytest.approx(1.112, abs=0.01)
    assert scenario_comparison(get_scenario("two_robot_1m")).ratio(initial) == pytest.approx(1.107, abs=0.01)
