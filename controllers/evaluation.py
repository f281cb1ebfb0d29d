"""How good a shared gain is on a scenario: cost ratio to the centralised LQR and closed-loop stability.

The graph is frozen for the comparison: `start` is the range graph at the nominal starts (a star for the
4-robot scenario), `formation` the one at the offsets (complete for 4 robots). Initial errors are those of
episode starts drawn as in training, with a fixed seed, so every controller meets the same states.
"""

from __future__ import annotations

import numpy as np

from controllers.errors import UnknownNameError
from controllers.graph import Array, effective_pinning, pinned_laplacian, range_adjacency
from controllers.lqr import CostComparison, ErrorSystem
from controllers.scenarios import Scenario, sample_initial_states

GRAPHS = ("start", "formation")
COST_SAMPLES = 201
COST_SEED = 12345


def evaluation_graph(scenario: Scenario, graph: str) -> tuple[Array, Array]:
    """`(adjacency, pinning)` of the frozen graph named `graph`."""
    if graph not in GRAPHS:
        raise UnknownNameError("evaluation graph", graph, list(GRAPHS))
    points = scenario.start_array if graph == "start" else scenario.formation.offset_array
    adjacency = range_adjacency(points, scenario.formation.comm_range)
    return adjacency, effective_pinning(adjacency, scenario.formation.pinning_array)


def error_system(
    scenario: Scenario, graph: str, r_self: float = 1.0, r_neighbour: float = 0.3, q_weight: float = 1.0
) -> ErrorSystem:
    adjacency, pinning = evaluation_graph(scenario, graph)
    return ErrorSystem.from_graph(adjacency, pinning, r_self, r_neighbour, q_weight)


def scenario_comparison(
    scenario: Scenario,
    graph: str = "formation",
    dt: float | None = None,
    *,
    samples: int = COST_SAMPLES,
    seed: int = COST_SEED,
    **cost_weights: float,
) -> CostComparison:
    """Cost ratios to LQR on `scenario`'s frozen `graph` (continuous cost if `dt` is None)."""
    adjacency, pinning = evaluation_graph(scenario, graph)
    system = ErrorSystem.from_graph(adjacency, pinning, **cost_weights)
    q0, p0, _ = scenario.reference().at(0.0)
    q, p = sample_initial_states(np.random.default_rng(seed), scenario, samples=samples)
    stacked = np.concatenate([q - scenario.formation.offset_array - q0, p - p0], axis=-1)
    e0 = np.einsum("ij,sjk->sik", pinned_laplacian(adjacency, pinning), stacked).reshape(samples, -1)
    return CostComparison(system, e0, dt)


def stabilises(scenario: Scenario, gain: Array, dt: float) -> bool:
    """True if the shared gain is stable on every frozen graph, in continuous time and sampled at `dt`."""
    return all(error_system(scenario, g).is_stable(gain, d) for g in GRAPHS for d in (None, dt))


def cost_report(scenario: Scenario, gain: Array, initial_gain: Array, dt: float, **cost_weights: float) -> dict[str, float]:
    """Cost ratios of `gain` to LQR and to `initial_gain` on both frozen graphs, in continuous time and sampled
    at `dt` (keys like `formation_continuous_to_lqr`). Not the best shared gain's: a property of the scenario,
    not of the gain, its search costs more than the rest (`CostComparison.best_shared_gain`)."""
    report: dict[str, float] = {}
    for graph in GRAPHS:
        for label, step in (("continuous", None), ("sampled", dt)):
            comparison = scenario_comparison(scenario, graph, step, **cost_weights)  # type: ignore[arg-type]  # CostWeights' keys
            ratio, initial = comparison.ratio(gain), comparison.ratio(initial_gain)
            report[f"{graph}_{label}_to_lqr"] = ratio
            report[f"{graph}_{label}_initial_to_lqr"] = initial
            report[f"{graph}_{label}_to_initial"] = ratio / initial
    return report
