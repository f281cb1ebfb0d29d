"""Training time (the whole `p3dx-hil train` process and its parts), N-scaling, cost ratios to LQR and
deployment spacing errors; prints figures.

    python benchmarks/bench_training.py [--quick]

About two minutes on 2 cores. `--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: every
training 2 episodes, one run of each process, the 2- and 4-robot rings of 50 steps, one cost comparison and one
deployment; the same lines printed, their figures of those sizes.
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np

import controllers.training as training
from controllers.actor_critic import make_basis
from controllers.deployment import FormationController, Policy, simulate_deployment
from controllers.evaluation import scenario_comparison
from controllers.latency import Accelerations
from controllers.learning import ConsensusStep, GraphTerms, StepGains
from controllers.lqr import shared_gain
from controllers.pretrained import load_pretrained, metadata_for
from controllers.scenarios import SCENARIOS, get_scenario, ring_scenario
from controllers.training import TrainingConfig, train

STARTS = np.array([[0.0, 0.0, 0.0], [-1.0, -1.5, 0.0]])
CONFIG = Path(__file__).resolve().parents[1] / "configs" / "train" / "two_robot_1m.yaml"
CLI = "from p3dx_hil.cli import main; raise SystemExit(main())"
# what `train`'s main imports (the module itself imports only what its parser needs)
TRAIN_IMPORTS = "import numpy, controllers.training, controllers.pretrained, p3dx_hil.cli.train"


def best_wall(command: list[str], runs: int = 3) -> float:
    """The shortest wall time of `runs` runs of a process (the least disturbed by the machine's other work)."""
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
        times.append(time.perf_counter() - start)
    return min(times)


def whole_process(quick: bool) -> None:
    """`p3dx-hil train configs/train/two_robot_1m.yaml` as a user runs it, and where its time goes."""
    runs = 1 if quick else 3
    with tempfile.TemporaryDirectory() as out:
        train_cmd = [sys.executable, "-c", CLI, "train", str(CONFIG), "--out", out, *(["--episodes", "2"] if quick else [])]
        drawn, bare = best_wall(train_cmd, runs), best_wall([*train_cmd, "--no-plot"], runs)
    python = best_wall([sys.executable, "-c", "pass"], runs)
    imports = best_wall([sys.executable, "-c", TRAIN_IMPORTS], runs) - python
    print(f"p3dx-hil train {CONFIG.name}{' --episodes 2' if quick else ''}: best of {runs} {drawn:.2f} s with the figure, "
          f"{bare:.2f} s with --no-plot (python itself {python:.2f} s, the training's imports {imports:.2f} s)")
    config = load_pretrained("two_robot_1m").config
    if quick:
        config = dataclasses.replace(config, episodes=2)
    untracked, result = timed(config)
    start = time.perf_counter()
    tracked = train(config)
    with_cost = time.perf_counter() - start
    start = time.perf_counter()
    metadata_for(tracked, "bench")
    metadata = time.perf_counter() - start
    from p3dx_hil.output.plots import plot_training

    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        plot_training(tracked, Path(out) / "figure.png")
        figure = time.perf_counter() - start
    print(f"  of it: loop {untracked:.2f} s ({1e6 * untracked / result.history.steps.sum():.1f} us/step), "
          f"per-episode cost {with_cost - untracked:.2f} s, metadata (cost report) {metadata:.2f} s, "
          f"figure {figure:.2f} s (matplotlib's import included)")
    step_parts(config, 500 if quick else 20_000)


def step_parts(config: TrainingConfig, calls: int) -> None:
    """CPU time of one call of each part of a 2-robot step, on a trained actor's arrays: what the training loop
    pays for the shared update (`ConsensusStep`, also the robots' learner's) whatever its model does, and the
    floor of its numpy calls."""
    import timeit

    basis, actor = make_basis(config.basis), load_pretrained("two_robot_1m")
    terms = GraphTerms.of(np.ones((2, 2)) - np.eye(2), np.array([1.0, 0.0]), config.weighting, config.cost)
    step = ConsensusStep(basis, 2)
    step.use(terms)
    step.at(StepGains.at_episode(10, config.dt))
    step.weights = np.hstack([actor.critic, actor.actor])
    step.errors[...] = np.array([[0.1, -0.2, 0.05, 0.0], [0.3, 0.1, -0.1, 0.2]]).T
    step.act()
    step.actions.dot(terms.laplacian.T, step.rates)
    cost = {name: 1e6 * min(timeit.repeat(call, timer=time.process_time, number=calls, repeat=3)) / calls
            for name, call in (("act", step.act), ("learn", step.learn))}
    rows, table, out = np.random.default_rng(0).random((8, 2)), np.eye(8), np.zeros((8, 2))
    floor = 1e6 * min(timeit.repeat(lambda: table.dot(rows, out), timer=time.process_time, number=calls, repeat=3)) / calls
    print(f"  the shared step, us CPU a call: act {cost['act']:.1f} ({len(step._act)} numpy calls), learn "
          f"{cost['learn']:.1f} ({len(step._learn)} numpy calls); one numpy product on 8x2 rows: {floor:.2f}")


def timed(config: TrainingConfig) -> tuple[float, training.TrainingResult]:
    start = time.perf_counter()
    result = train(config, track_cost=False)
    return time.perf_counter() - start, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: small sizes, a few seconds")
    quick = parser.parse_args().quick
    whole_process(quick)
    two = load_pretrained("two_robot_1m")
    config = dataclasses.replace(two.config, episodes=2) if quick else two.config
    runs = [timed(config) for _ in range(1 if quick else 3)]
    seconds, result = min(runs, key=lambda run: run[0])
    print(f"2-robot, {config.episodes} episodes x {config.episode_steps} steps: best of {len(runs)} {seconds:.2f} s "
          f"(runs {', '.join(f'{s:.2f}' for s, _ in runs)} s) "
          f"({1e6 * seconds / result.history.steps.sum():.1f} us/step), collisions {int(result.history.collisions.sum())}, "
          f"final disagreement {result.history.actor_disagreement[-1]:.1e}")
    for name in ("two_robot_1m",) if quick else ("two_robot_1m", "four_robot_sim"):
        actor = load_pretrained(name)
        gain = shared_gain(*actor.gains)
        for graph in ("formation",) if quick else ("start", "formation"):
            for dt in (None,) if quick else (None, 0.1):
                c = scenario_comparison(actor.scenario, graph, dt)
                print(f"{name:15s} {graph:9s} {'10 Hz' if dt else 'cont.':5s} cost/LQR learned {c.ratio(gain):.4f} "
                      f"(ratio of means {c.ratio_of_means(gain):.4f})  initial {c.ratio(shared_gain(0.5, 1.0)):.4f}  "
                      f"best shared {c.best_shared_gain()[2]:.4f}")
    episodes, steps = (2, 50) if quick else (20, 300)
    print(f"training time vs N (robots on a ring, {episodes} episodes x {steps} steps):")
    for n in (2, 4) if quick else (2, 4, 8, 16, 32, 64):
        scenario = ring_scenario(n)
        with mock.patch.dict(SCENARIOS, {scenario.name: scenario}):
            seconds, result = timed(TrainingConfig(scenario=scenario.name, episodes=episodes, steps=steps))
        print(f"  N={n:3d}: {seconds:6.2f} s, {1e6 * seconds / result.history.steps.sum():7.1f} us/step, "
              f"collisions {int(result.history.collisions.sum())}, disagreement {result.history.actor_disagreement[-1]:.1e}")
    sc = get_scenario("two_robot_1m")
    cases = [("learned", two.gains)] if quick else [("learned", two.gains),
                                                    ("best shared", scenario_comparison(sc).best_shared_gain()[:2])]
    for label, gains in cases:
        for lookahead in (0.15,) if quick else (0.15, 0.3):
            for noise in (True,) if quick else (False, True):
                controller = FormationController(sc.formation, sc.reference(), Policy(*gains), lookahead)
                kw = {"velocity_noise": (0.005, 0.01), "pose_noise": (0.005, 0.005)} if noise else {}
                phases = simulate_deployment(controller, STARTS, accelerations=Accelerations(), planned=0.0, **kw).phases
                print(f"deploy {label:11s} l={lookahead:.2f} {'noisy' if noise else 'clean'}: " + "  ".join(
                    f"{k} rms {100 * v.rms:.2f} max {100 * v.max:.2f} cm" for k, v in phases.items()))


if __name__ == "__main__":
    from p3dx_hil.cli.train import single_threaded_blas

    with single_threaded_blas():  # as `p3dx-hil train` runs
        main()
