"""A whole learning session on embedded robots, lock-step, against `train` on the model; prints figures.

    python benchmarks/bench_learning.py [--episodes 200] [--robots 2|4] [--no-stop] [--seeds K] [--quick]

Learns with configs/learn/two_robot.yaml or configs/learn/four_robot.yaml (`p3dx-hil learn CONFIG --fast`):
wall and CPU time of this process (the machine may be shared), ticks, the real-time factor (simulated s
over wall s), the learned actor's cost over the centralised LQR on both frozen graphs, the weight
disagreement after the last gossip; then the same update on the error model (`train` with the config's
learning block) for the same episodes, and its cost over LQR measured the same way, and `train` on the whole
budget (no stop rule), as the shipped actors are trained. `--no-stop`: no stop rule for the robots either
(the config's `stop_tolerance` set to 0), every episode of the budget runs. `--seeds K`: K sessions, the
config's seed and the next ones, and the spread of learned minus train's figures over them.

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: one episode; the same lines printed.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

from controllers.experience import ConsensusLearner
from controllers.training import train
from drivers.clock import SimClock
from p3dx_hil.config.learn import LearnConfig, load_learn_config
from p3dx_hil.learning.session import learn

QUICK = {"episodes": 1}  # --quick

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
LEARN_CONFIGS = {2: CONFIGS / "learn" / "two_robot.yaml", 4: CONFIGS / "learn" / "four_robot.yaml"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--robots", type=int, choices=sorted(LEARN_CONFIGS), default=2)
    parser.add_argument("--no-stop", action="store_true", help="run every episode (stop_tolerance 0)")
    parser.add_argument("--seeds", type=int, default=1, help="sessions with the config's seed, +1, ...: the spread")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    config = load_learn_config(LEARN_CONFIGS[args.robots])
    if args.no_stop:
        config = replace(config, training=replace(config.training, stop_tolerance=0.0))
    gaps = []
    for seed in range(config.training.seed, config.training.seed + args.seeds):
        seeded = replace(config, training=replace(config.training, seed=seed))
        print(f"seed {seed}:")
        gaps.append(session(seeded, LEARN_CONFIGS[args.robots].relative_to(CONFIGS.parent).as_posix(), args.episodes))
    if args.seeds > 1:
        worst = np.abs(gaps).max(axis=0)
        print(f"{args.seeds} seeds: learned minus train's whole budget, formation graph {_spread(gaps, 0)}, start graph "
              f"{_spread(gaps, 1)}; the largest |difference| {worst[0]:.4f} and {worst[1]:.4f}")


def _spread(gaps: list[tuple[float, float]], column: int) -> str:
    values = np.array(gaps)[:, column]
    return f"mean {values.mean():+.4f}, range {values.min():+.4f} .. {values.max():+.4f}"


def session(config: LearnConfig, name: str, episodes: int) -> tuple[float, float]:
    """One learning session and `train` beside it, printed; returns learned minus train's (whole budget) cost
    over LQR on the formation and the start graph."""
    with TemporaryDirectory() as tmp:
        wall, cpu = time.perf_counter(), time.process_time()
        result = learn(config, tmp, clock=SimClock(), episodes=episodes)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    ticks = sum(r.steps for r in result.records)
    simulated = ticks * config.run.dt
    s = result.summary
    print(f"learn {name} --fast: {len(result.records)} episodes, {ticks} ticks "
          f"({simulated:.0f} s simulated) in {wall:.1f} s wall, {cpu:.1f} s CPU: real-time factor {simulated / wall:.0f} "
          f"(wall), {simulated / cpu:.0f} (CPU); {1e3 * cpu / ticks:.2f} ms CPU/tick")
    print(f"  learned: cost/LQR {s['cost_over_lqr']:.4f} (formation graph), {s['cost_over_lqr_start']:.4f} (start graph); "
          f"k_q={s['k_q']:.4f} k_p={s['k_p']:.4f}; weight disagreement {s['weight_disagreement']:.1e}; "
          f"episodes ended: {s['ended']}" + ("; settled (the stop rule)" if s["settled"] else "")
          + (f"; STOPPED: {result.stopped}" if result.stopped else ""))
    trained = {}
    for label, training in (("the same update and episodes", replace(config.training, episodes=episodes)),
                            ("the whole budget, no stop rule", replace(config.training, episodes=episodes,
                                                                      stop_tolerance=0.0))):
        cpu = time.process_time()
        model_run = train(training, track_cost=False)
        cpu = time.process_time() - cpu
        model = ConsensusLearner(training, np.hstack([model_run.critic, model_run.actor]))
        k_q, k_p = model_run.gains
        trained[label] = (model.cost_over_lqr(), model.cost_over_lqr("start"))
        print(f"  train on the model, {label}: {len(model_run.history.steps)} episodes, cost/LQR "
              f"{trained[label][0]:.4f} (formation graph), {trained[label][1]:.4f} (start graph); "
              f"k_q={k_q:.4f} k_p={k_p:.4f}; {cpu:.1f} s CPU")
    whole = trained["the whole budget, no stop rule"]
    return s["cost_over_lqr"] - whole[0], s["cost_over_lqr_start"] - whole[1]


if __name__ == "__main__":
    main()
