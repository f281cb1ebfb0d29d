"""What an episode's early end costs: the steps it did not get to play, each at the worst a tick of them could be.

Every reward is minus a cost, so an episode that ends early stops paying: without a charge for the end a learner
finds that driving the robots into the supervisor's safety stop pays (PPO learned it in 150k samples, 10 of 10
evaluation episodes ending on the safety distance with a return above the zero policy's). A stop (the safety
distance, a stale link, a fault, a non-finite command, leaving the arena) therefore charges each agent, once, on
the step it ends, `charge x the steps left`, with `charge` (per step, the same for every agent) by default the
worst tick of what the robots do after a stop: stand. That is the largest stage cost any agent pays with the
robots standing still at the config's start poses while the reference runs the episode (the zero policy's
worst tick), and at least the worst tick of holding the formation exactly (`R_ii |a0|^2 + R_ij sum_j |a0|^2`,
the reference's accelerations): so no early end beats holding the formation to the episode's end.
"""

from __future__ import annotations

import numpy as np

from controllers.learning import CostWeights, GraphCache, stage_cost
from p3dx_hil.config.run import RunConfig


def standing_charge(config: RunConfig, cost: CostWeights, steps: int) -> float:
    """The default charge per step left (see the module): over the `steps` ticks of an episode of `config`."""
    from p3dx_hil.compose.runner import build_controller

    controller, _ = build_controller(config)
    n = len(config.robots)
    poses = np.array([rc.start_pose for rc in config.robots], dtype=float)
    still, graph, worst = np.zeros((n, 2)), GraphCache(cost=cost), 0.0
    for k in range(steps):
        step = controller.step(k * config.dt, poses, still)
        adjacency = np.ones((n, n)) - np.eye(n) if step.adjacency is None else np.asarray(step.adjacency, float)
        terms = graph(adjacency, np.zeros(n) if step.pinning is None else step.pinning)
        standing = stage_cost(np.asarray(step.errors, float), still, terms)
        a0 = np.zeros((n, 2)) if step.accelerations is None else np.asarray(step.accelerations, float)
        holding = stage_cost(np.zeros((n, 4)), a0, terms)  # e = 0: each point accelerates with the reference
        worst = max(worst, float(standing.max()), float(holding.max()))
    return worst
