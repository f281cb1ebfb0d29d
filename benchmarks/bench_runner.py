"""Per-tick compute of the run loop: read, filter, policy, clamp, encode, for 2 and 16 robots.

    python benchmarks/bench_runner.py [--ticks 300] [--quick]

Robots are in-process emulators on a SimClock: SIPs are produced while the loop sleeps, outside the
timed tick; the tick's time includes the emulator decoding the commands it is sent (an in-process
write). Prints p50 and p99 per tick and per robot, for the command path and for the whole tick.

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: 30 ticks; the same lines printed.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

from drivers.clock import SimClock
from p3dx_hil.compose.runner import Experiment
from p3dx_hil.config.run import RobotEntry, default_config

QUICK = {"ticks": 30}  # --quick


def ring_config(n: int, ticks: int):
    base = default_config(None)
    if n == 2:
        return replace(base, steps=ticks, cycle="timer")  # every robot's command in one timed tick
    radius = 1.2 * n / (2 * math.pi) + 1.0
    robots = tuple(
        RobotEntry(f"r{i}", "embedded", start_pose=(radius * math.cos(a), radius * math.sin(a), a + math.pi / 2),
                    offset=(radius * math.cos(a), radius * math.sin(a)), pinned=i == 0)
        for i, a in enumerate(float(a) for a in np.linspace(0, 2 * math.pi, n, endpoint=False))
    )
    return replace(base, robots=robots, steps=ticks, safety_distance=0.3, cycle="timer")


class TimedExperiment(Experiment):
    """Times each tick, and its command path: from the tick's start to the snapshot, which the loop takes
    once every command is written (the recording and the display come after)."""

    def sense(self):
        self._start = time.perf_counter()
        return super().sense()

    def act(self, *args, **kwargs):  # whatever the loop's act takes (actions, a learner's share)
        reason = super().act(*args, **kwargs)
        self.tick_times.append(time.perf_counter() - self._start)
        return reason

    def _snapshot(self, *args):
        self.command_times.append(time.perf_counter() - self._start)
        return super()._snapshot(*args)


def measure(n: int, ticks: int) -> dict[str, float]:
    from p3dx_hil.compose import runner

    config = ring_config(n, ticks)
    clock = SimClock()
    original = runner.Experiment
    runner.Experiment = TimedExperiment  # type: ignore[misc]
    TimedExperiment.tick_times, TimedExperiment.command_times = [], []
    try:
        with TemporaryDirectory() as tmp:
            config = replace(config, record=replace(config.record, mcap=False))
            result, _ = runner.run_experiment(config, clock=clock, run_dir=Path(tmp))
    finally:
        runner.Experiment = original  # type: ignore[misc]
    ticks, commands = (np.array(times[5:]) * 1e3 for times in (TimedExperiment.tick_times, TimedExperiment.command_times))
    return {"robots": n, "ticks": len(ticks), "stop": result.stop_reason,
            **{f"{label}_p{q}_ms": float(np.percentile(times, q)) for label, times in (("tick", ticks), ("command", commands))
               for q in (50, 99)}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=300)
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    print("per-tick host compute, lock-step; command path = read+filter+policy+clamp+encode, "
          "whole tick = that + recording (CSV, summary.json) + display")
    for n in (2, 16):
        m = measure(n, args.ticks)
        for label in ("command", "tick"):
            p50, p99 = m[f"{label}_p50_ms"], m[f"{label}_p99_ms"]
            print(f"  {m['robots']:2d} robots, {'command path' if label == 'command' else 'whole tick  '}: "
                  f"p50 {p50:.3f} ms, p99 {p99:.3f} ms = {p99 / n:.3f} ms p99 per robot ({m['ticks']} ticks, {m['stop']})")


if __name__ == "__main__":
    main()
