"""How every stage grows with the number of robots, N = 2 .. 64, on the ring shape; prints a table and fitted exponents.

    python benchmarks/bench_scale.py [--sizes 2,4,8,16,32,64] [--episodes 5] [--ticks 300] [--learn-steps 300] [--quick]

Per N, in a fresh process (so its peak RSS is that N's alone), on `shape_scenario("ring", N)` (2 m apart, one robot
in four pinned, range 5 m): the centralised LQR and the initial policy's shared cost on the formation graph, sampled
at 10 Hz (`ErrorSystem.lqr(0.1)`, `shared_cost(K, 0.1)`, best of 3, one BLAS thread as `train` runs); `train`
seconds per episode (`--episodes` of 300 steps); `run --fast` host compute per tick, p50 and p99 (`--ticks` ticks
of the trained actor on N embedded robots answering as AMRISim, timed as benchmarks/bench_runner.py times them:
read, filter, policy, clamp, encode, record, display); `learn --fast` seconds per episode (one episode of
`--learn-steps` ticks from the nominal starts, no spread, so that it runs whole at every N: with the configs'
spread, 32 robots gathering from 1.25 x the ring came within the safety distance at tick 52); the process's peak
RSS. After each row, how the run and the learn episode ended. The growth exponent is the slope of log figure over log N, fitted
from N = 8 on (below, fixed costs dominate), or over every N if fewer than two are >= 8.

`--quick`: the suite's short mode (tests/test_benchmarks.py): N = 2, 4, 8, one train episode, 30 ticks, one learn
episode of 30 ticks; the same lines printed.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import numpy as np
import yaml
from threadpoolctl import threadpool_limits

QUICK = {"sizes": "2,4,8", "episodes": 1, "ticks": 30, "learn_steps": 30}  # --quick
COLUMNS = (  # key, heading, unit scale, format
    ("lqr_s", "LQR 10Hz", 1e3, "{:8.2f} ms"),
    ("shared_s", "shared 10Hz", 1e3, "{:8.2f} ms"),
    ("train_s", "train/episode", 1.0, "{:9.3f} s"),
    ("tick_p50_s", "run tick p50", 1e3, "{:8.2f} ms"),
    ("tick_p99_s", "run tick p99", 1e3, "{:8.2f} ms"),
    ("learn_s", "learn/episode", 1.0, "{:9.2f} s"),
    ("rss_mb", "peak RSS", 1.0, "{:8.0f} MB"),
)


def best(call: Any, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return min(times)


def one(n: int, episodes: int, ticks: int, learn_steps: int) -> dict[str, Any]:
    """Every figure at N robots, in this process."""
    from bench_runner import TimedExperiment  # benchmarks/ is this script's folder: on sys.path

    from controllers.evaluation import error_system
    from controllers.lqr import shared_gain
    from controllers.pretrained import metadata_for, weight_arrays
    from controllers.scenarios import shape_scenario
    from controllers.training import TrainingConfig, train
    from drivers.clock import SimClock
    from p3dx_hil.compose import runner
    from p3dx_hil.config.learn import load_learn_config
    from p3dx_hil.config.run import parse_run_config
    from p3dx_hil.learning.session import learn

    scenario = shape_scenario("ring", n)
    figures: dict[str, Any] = {"robots": n}
    with threadpool_limits(limits=1, user_api="blas"):
        system = error_system(scenario, "formation")
        gain = shared_gain(0.5, 1.0)  # the initial policy's
        figures["lqr_s"] = best(lambda: system.lqr(0.1))
        figures["shared_s"] = best(lambda: system.shared_cost(gain, 0.1))
        training = TrainingConfig(scenario=scenario.name, episodes=episodes, steps=300)
        start = time.perf_counter()
        result = train(training, track_cost=False)
        figures["train_s"] = (time.perf_counter() - start) / episodes
    with TemporaryDirectory() as tmp:
        actor = Path(tmp) / f"{scenario.name}.npz"
        np.savez(actor, **weight_arrays(result))
        actor.with_suffix(".json").write_text(json.dumps(metadata_for(result, scenario.name)), encoding="utf-8")
        data = {"controller": str(actor), "steps": ticks, "look_ahead": 1.0, "cycle": "timer",
                "formation": {"shape": "ring", "robots": n}, "record": {"out_dir": tmp, "mcap": False}}
        config = parse_run_config(data, "bench_scale", None)
        original = runner.Experiment
        runner.Experiment = TimedExperiment  # type: ignore[misc]
        TimedExperiment.tick_times, TimedExperiment.command_times = [], []
        try:
            run, _ = runner.run_experiment(config, clock=SimClock(), run_dir=Path(tmp) / "run")
        finally:
            runner.Experiment = original  # type: ignore[misc]
        tick_times = np.array(TimedExperiment.tick_times[5:])
        figures["tick_p50_s"], figures["tick_p99_s"] = (float(np.percentile(tick_times, q)) for q in (50, 99))
        path = Path(tmp) / "learn.yaml"
        path.write_text(yaml.safe_dump({**data, "record": {"out_dir": tmp, "mcap": False},
                                        "learning": {"episodes": 1, "steps": learn_steps, "stop_tolerance": 0.0,
                                                     "start_spread": 0.0, "start_heading": 0.0}}),
                        encoding="utf-8")
        learn_config = load_learn_config(path)
        start = time.perf_counter()
        session = learn(learn_config, Path(tmp) / "learned", clock=SimClock())
        figures["learn_s"] = time.perf_counter() - start
    (episode,) = session.records
    ends = {"run": f"{len(tick_times) + 5} ticks {run.stop_reason}", "learn": f"{episode.steps} ticks {episode.ended}"}
    figures["rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB
    return {**figures, **ends}


def exponent(sizes: list[int], values: list[float]) -> tuple[float, str]:
    fit = [(n, v) for n, v in zip(sizes, values, strict=True) if n >= 8]
    fit = fit if len(fit) >= 2 else list(zip(sizes, values, strict=True))
    slope = float(np.polyfit(np.log([n for n, _ in fit]), np.log([v for _, v in fit]), 1)[0])
    return slope, f"{fit[0][0]}..{fit[-1][0]}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="2,4,8,16,32,64")
    parser.add_argument("--episodes", type=int, default=5, help="train episodes (300 steps each)")
    parser.add_argument("--ticks", type=int, default=300, help="ticks of the timed run")
    parser.add_argument("--learn-steps", type=int, default=300, help="ticks of the one learn episode")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)  # the child: one N, figures as JSON
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(one(args.one, args.episodes, args.ticks, args.learn_steps)))
        return
    sizes = [int(x) for x in args.sizes.split(",")]
    print(f"ring of N robots; train: {args.episodes} x 300-step episodes, run --fast {args.ticks} ticks, "
          f"learn --fast 1 episode of {args.learn_steps} ticks; one process per N")
    print(f"{'robots':>6} " + " ".join(f"{heading:>13}" for _, heading, _, _ in COLUMNS))
    rows = []
    for n in sizes:
        child = [sys.executable, __file__, "--one", str(n), "--episodes", str(args.episodes), "--ticks",
                 str(args.ticks), "--learn-steps", str(args.learn_steps)]
        done = subprocess.run(child, capture_output=True, text=True, check=True)
        rows.append(json.loads(done.stdout.splitlines()[-1]))
        print(f"{n:>6} " + " ".join(f"{fmt.format(rows[-1][key] * scale):>13}" for key, _, scale, fmt in COLUMNS)
              + f"  run: {rows[-1]['run']}, learn: {rows[-1]['learn']}", flush=True)
    fits = [exponent(sizes, [row[key] for row in rows]) for key, _, _, _ in COLUMNS]
    print(f"{'growth':>6} " + " ".join(f"{'N^' + format(slope, '.2f'):>13}" for slope, _ in fits)
          + f"  (fitted over N = {fits[0][1]})")


if __name__ == "__main__":
    main()
