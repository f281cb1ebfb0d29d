"""Training time, N-scaling, cost ratios to LQR and deployment spacing errors; prints figures.

Run: `python benchmarks/bench_training.py` (about a minute on 2 cores).
"""

from __future__ import annotations

import time
from unittest import mock

import numpy as np

import controllers.training as training
from controllers.deployment import FormationController, Policy, simulate_deployment
from controllers.evaluation import scenario_comparison
from controllers.latency import Accelerations
from controllers.lqr import shared_gain
from controllers.pretrained import load_pretrained
from controllers.scenarios import SCENARIOS, get_scenario, ring_scenario
from controllers.training import TrainingConfig, train

STARTS = np.array([[0.0, 0.0, 0.0], [-1.0, -1.5, 0.0]])


def timed(config: TrainingConfig) -> tuple[float, training.TrainingResult]:
    start = time.perf_counter()
    result = train(config, track_cost=False)
    return time.perf_counter() - start, result


def main() -> None:
    two = load_pretrained("two_robot_1m")
    runs = [timed(two.config) for _ in range(3)]
    seconds, result = min(runs, key=lambda run: run[0])
    print(f"2-robot, {two.config.episodes} episodes x {two.config.episode_steps} steps: best of 3 {seconds:.2f} s "
          f"(runs {', '.join(f'{s:.2f}' for s, _ in runs)} s) "
          f"({1e6 * seconds / result.history.steps.sum():.1f} us/step), collisions {int(result.history.collisions.sum())}, "
          f"final disagreement {result.history.actor_disagreement[-1]:.1e}")
    for name in ("two_robot_1m", "four_robot_sim"):
        actor = load_pretrained(name)
        gain = shared_gain(*actor.gains)
        for graph in ("start", "formation"):
            for dt in (None, 0.1):
                c = scenario_comparison(actor.scenario, graph, dt)
                print(f"{name:15s} {graph:9s} {'10 Hz' if dt else 'cont.':5s} cost/LQR learned {c.ratio(gain):.4f} "
                      f"(ratio of means {c.ratio_of_means(gain):.4f})  initial {c.ratio(shared_gain(0.5, 1.0)):.4f}  "
                      f"best shared {c.best_shared_gain()[2]:.4f}")
    print("training time vs N (robots on a ring, 20 episodes x 300 steps):")
    for n in (2, 4, 8, 16, 32, 64):
        scenario = ring_scenario(n)
        with mock.patch.dict(SCENARIOS, {scenario.name: scenario}):
            seconds, result = timed(TrainingConfig(scenario=scenario.name, episodes=20, steps=300))
        print(f"  N={n:3d}: {seconds:6.2f} s, {1e6 * seconds / result.history.steps.sum():7.1f} us/step, "
              f"collisions {int(result.history.collisions.sum())}, disagreement {result.history.actor_disagreement[-1]:.1e}")
    sc = get_scenario("two_robot_1m")
    for label, gains in (("learned", two.gains), ("best shared", scenario_comparison(sc).best_shared_gain()[:2])):
        for lookahead in (0.15, 0.3):
            for noise in (False, True):
                controller = FormationController(sc.formation, sc.reference(), Policy(*gains), lookahead)
                kw = {"velocity_noise": (0.005, 0.01), "pose_noise": (0.005, 0.005)} if noise else {}
                phases = simulate_deployment(controller, STARTS, accelerations=Accelerations(), planned=0.0, **kw).phases
                print(f"deploy {label:11s} l={lookahead:.2f} {'noisy' if noise else 'clean'}: " + "  ".join(
                    f"{k} rms {100 * v.rms:.2f} max {100 * v.max:.2f} cm" for k, v in phases.items()))


if __name__ == "__main__":
    main()
