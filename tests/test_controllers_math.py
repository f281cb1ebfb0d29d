"""Graph, consensus weights, formation error, references, scenarios, LQR."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from controllers.errors import ControllersError, UnknownNameError
from controllers.evaluation import cost_report, error_system, scenario_comparison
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
from controllers.pretrained import load_pretrained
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


@pytest.mark.parametrize("ref", [LineThenCircle(), LineThenCircle(0.2, 3.0, 2.0, (1.0, -2.0), 2.5), PaperSinusoid()])
def test_a_reference_at_one_time_is_the_arrays_way_bit_for_bit(ref) -> None:
    """The run loop asks for one time a tick; that path (floats) gives what the arrays' way gives, to the bit
    and the sign of a zero, on the line, on the circle, at the turn and at t < 0."""
    times = [*np.random.default_rng(0).uniform(-5.0, 80.0, 2000), 0.0, -0.0, 3.0, 35.0, *(0.1 * k + 0.15 for k in range(900))]
    for t in times:
        for one, arrays in zip(ref.at(float(t)), ref.at(np.asarray(t)), strict=True):
            assert one.shape == arrays.shape == (2,) and np.array_equal(one, arrays)
            assert np.array_equal(np.signbit(one), np.signbit(arrays))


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


def _path(n: int) -> np.ndarray:
    return np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1)


SYSTEMS = {  # uniform input weights (a pair, a complete graph, a ring) and not (a star, a path: degrees differ)
    "two_robot_1m": lambda: error_system(get_scenario("two_robot_1m"), "formation"),
    "four_robot_sim start (star)": lambda: error_system(get_scenario("four_robot_sim"), "start"),
    "four_robot_sim formation (complete)": lambda: error_system(get_scenario("four_robot_sim"), "formation"),
    "ring of 12": lambda: error_system(ring_scenario(12), "formation"),
    "path of 9, two pinned, other weights": lambda: ErrorSystem.from_graph(
        _path(9), np.eye(9)[0] + np.eye(9)[5], r_self=0.7, r_neighbour=0.45, q_weight=1.6),
}
# a gain that couples the axes (the 10-monomial basis's kind): the modes' stage is then not `(x) I2`
COUPLED = shared_gain(0.83, 1.15) + np.array([[0.0, 0.12, 0.05, -0.2], [-0.07, 0.0, 0.15, 0.1]])


@pytest.mark.parametrize("name", SYSTEMS)
def test_structured_solutions_are_scipys_on_the_whole_system(name) -> None:
    """lqr.py solves one axis's Riccati equation and a shared gain's Lyapunov equation mode by mode of `M`;
    scipy's solvers on the whole 4N-state matrices are the reference."""
    system = SYSTEMS[name]()
    for dt in (None, 0.1):
        a, b = (system.A, system.B) if dt is None else system.discretised(dt)
        q, r = (system.Q, system.R) if dt is None else (system.Q * dt, system.R * dt)
        if dt is None:
            p = sla.solve_continuous_are(a, b, q, r)
            k = np.linalg.solve(r, b.T @ p)
        else:
            p = sla.solve_discrete_are(a, b, q, r)
            k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        k_lqr, p_lqr = system.lqr(dt)
        assert np.abs(p_lqr - p).max() < 1e-11 * np.abs(p).max()
        assert np.abs(k_lqr - k).max() < 1e-11 * np.abs(k).max()
        for gain in (shared_gain(0.83, 1.15), COUPLED):
            assert system.is_stable(gain, dt)
            k_global = system.global_gain(gain)
            stage = q + k_global.T @ r @ k_global
            closed = system.closed_loop(gain, dt)
            if dt is None:
                shared = sla.solve_continuous_lyapunov(closed.T, -stage)
            else:
                shared = sla.solve_discrete_lyapunov(closed.T, stage)
            assert np.abs(system.shared_cost(gain, dt) - shared).max() < 1e-11 * np.abs(shared).max()


def test_stability_is_the_whole_closed_loop_s() -> None:
    """Read from `M`'s modes, stable exactly when every eigenvalue of the whole closed loop is stable."""
    system = SYSTEMS["path of 9, two pinned, other weights"]()
    rng = np.random.default_rng(3)
    seen = set()
    for _ in range(60):
        gain = shared_gain(*rng.uniform(-0.5, 8.0, 2)) + rng.normal(0, 0.5, (2, 4))
        for dt in (None, 0.1):
            eig = np.linalg.eigvals(system.closed_loop(gain, dt))
            whole = bool(np.all(eig.real < 0) if dt is None else np.all(np.abs(eig) < 1))
            assert system.is_stable(gain, dt) == whole
            assert np.isinf(system.shared_cost(gain, dt)).all() == (not whole)
            seen.add(whole)
    assert seen == {True, False}


def test_lqr_and_shared_costs_of_32_robots_solve_their_equations() -> None:
    """Out of reach of a (4N)^2 Kronecker operator (16384^2 at 32 robots); residuals on the whole system."""
    system = error_system(ring_scenario(32), "formation")
    k, p = system.lqr()
    residual = system.A.T @ p + p @ system.A - p @ system.B @ k + system.Q
    assert np.abs(residual).max() < 1e-9 * np.abs(p).max()
    assert np.allclose(k, np.linalg.solve(system.R, system.B.T @ p))
    closed = system.closed_loop(COUPLED, 0.1)
    k_global = system.global_gain(COUPLED)
    shared = system.shared_cost(COUPLED, 0.1)
    stein = closed.T @ shared @ closed - shared + 0.1 * (system.Q + k_global.T @ system.R @ k_global)
    assert np.abs(stein).max() < 1e-12 * np.abs(shared).max()
    assert np.linalg.eigvalsh(shared).min() > 0  # a cost: positive definite
    above = np.linalg.eigvalsh(system.shared_cost(COUPLED) - p)  # the optimum: no gain costs less from any e0
    assert above.min() > -1e-9 * np.abs(p).max() and above.max() > 0


def test_the_shipped_actors_cost_figures_are_reproduced() -> None:
    """The cost ratios stored with the shipped actors (computed by the numpy Newton/Kronecker solvers this
    module had before scipy's) to 1e-9: the 2- and 4-robot figures did not move."""
    for name in ("two_robot_1m", "four_robot_sim"):
        actor, scenario = load_pretrained(name), get_scenario(name)
        stored = actor.metadata["cost_ratios"]
        report = cost_report(scenario, shared_gain(*actor.gains), shared_gain(0.5, 1.0), actor.config.dt)
        for key, value in report.items():
            assert value == pytest.approx(stored[key], abs=1e-9), (name, key)
        for graph in ("start", "formation"):
            for label, dt in (("continuous", None), ("sampled", actor.config.dt)):
                best = scenario_comparison(scenario, graph, dt).best_shared_gain()[2]
                assert best == pytest.approx(stored[f"{graph}_{label}_best_shared_to_lqr"], abs=1e-9), (name, graph)


def test_initial_policy_cost_ratios_match_the_recipe() -> None:
    four = get_scenario("four_robot_sim")
    initial = shared_gain(0.5, 1.0)
    assert scenario_comparison(four, "start").ratio(initial) == pytest.approx(1.078, abs=0.01)
    assert scenario_comparison(four, "formation").ratio(initial) == pytest.approx(1.112, abs=0.01)
    assert scenario_comparison(get_scenario("two_robot_1m")).ratio(initial) == pytest.approx(1.107, abs=0.01)
