"""How old each robot's pose is when its command is computed, for a whole team in real time (`cycle: sip`):
per robot the p99 of `<robot>.pose_age_s` over a run's ticks, the worst robot's and the median robot's, and the
deadline misses, run after run, with the load average beside each (the figure means little on a busy machine).

    python benchmarks/bench_team_pose_age.py [--config configs/run/ring_16_sim.yaml] [--runs 3] [--steps 300]
                                             [--dashboard WxH [--in-process]] [--quick]
    python benchmarks/bench_team_pose_age.py --ticks runs/<a>/ticks.csv [runs/<b>/ticks.csv ...]

Real time on the config's embedded robots (TCP emulators on loopback, one reader thread a robot). `--dashboard
120x40` adds the live dashboard as `run` shows it on a terminal of that size (in its own process, as `run`
starts it: `p3dx_hil.output.display`), rendered to /dev/null, so its frames cost what they cost on a screen;
`--in-process` draws it as `run` did before, on a thread of the run's process. `--ticks`: the same figures
from run folders already written (e.g. by `p3dx-hil run CONFIG --steps 300`).

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: one run of 10 steps of the
four-robot config; the same lines printed.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

QUICK = {"runs": 1, "steps": 10, "config": "configs/run/four_robot_sim.yaml"}  # --quick


def pose_ages(ticks: Path) -> tuple[dict[str, np.ndarray], int]:
    """Each robot's pose age (s) tick by tick (ticks before its first command left out), and the deadline misses."""
    with open(ticks) as f:
        rows = list(csv.DictReader(f))
    names = [c[: -len(".pose_age_s")] for c in rows[0] if c.endswith(".pose_age_s")] if rows else []
    ages = {}
    for name in names:
        a = np.array([float(r[f"{name}.pose_age_s"]) for r in rows])
        ages[name] = a[np.isfinite(a)]
    return ages, int(rows[-1]["deadline_misses"]) if rows else 0


def report(label: str, ticks: Path, load: str) -> float:
    """One line for a run: the worst robot's p99, the median robot's, the largest age; the worst p99 returned."""
    ages, misses = pose_ages(ticks)
    p99 = {name: float(np.percentile(a, 99)) * 1000 for name, a in ages.items() if len(a)}
    if not p99:
        print(f"{label}: no command recorded (load {load})")
        return math.nan
    worst = max(p99, key=lambda n: p99[n])
    largest = max(float(a.max()) for a in ages.values() if len(a)) * 1000
    over = sum(v > 5.0 for v in p99.values())
    print(f"{label}: {len(p99)} robots, pose age p99 worst {p99[worst]:.1f} ms ({worst}), median robot "
          f"{float(np.median(list(p99.values()))):.1f} ms, {over} over 5 ms, max {largest:.1f} ms; "
          f"deadline misses {misses}; load {load}")
    return p99[worst]


def load_average() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:  # not on this platform
        return "?"


def one_run(config, out: Path, dashboard: str | None, in_process: bool) -> None:
    from drivers.clock import WallClock
    from p3dx_hil.compose.runner import run_experiment

    listeners = []
    if dashboard:
        width, height = (int(v) for v in dashboard.lower().split("x"))
        limits = {"stale_after": config.stale_after, "safety_distance": config.safety_distance}
        if in_process:  # rich's Live on a thread of the run's process (what `run` did before its display process)
            from rich.console import Console

            from p3dx_hil.output.telemetry import Telemetry

            screen = Console(file=open(os.devnull, "w"), force_terminal=True, width=width, height=height)  # noqa: SIM115
            listeners.append(Telemetry(screen, **limits))
        else:
            from p3dx_hil.output.display import DisplayProcess

            listeners.append(DisplayProcess(output=os.devnull, size=(width, height), **limits))
    try:
        run_experiment(config, clock=WallClock(), run_dir=out, listeners=listeners)
    finally:
        for listener in listeners:
            listener.close()
            if in_process:
                listener.console.file.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/run/ring_16_sim.yaml")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--dashboard", default=None, metavar="WxH", help="with the live dashboard of this size")
    parser.add_argument("--in-process", action="store_true",
                        help="the dashboard drawn by a thread of the run's process, not by its own process")
    parser.add_argument("--ticks", nargs="+", type=Path, help="ticks.csv of runs already written: their figures")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    if args.ticks:
        for path in args.ticks:
            report(str(path), path, "?")
        return
    from p3dx_hil.config.run import load_run_config

    base = load_run_config(args.config)
    config = replace(base, steps=args.steps, cycle="sip", record=replace(base.record, mcap=False))
    worst = []
    with TemporaryDirectory() as tmp:
        for k in range(args.runs):
            before = load_average()
            out = Path(tmp) / f"run{k}"
            one_run(config, out, args.dashboard, args.in_process)
            worst.append(report(f"run {k + 1}", out / "ticks.csv", f"{before} -> {load_average()}"))
    shown = f", dashboard {args.dashboard}" + (" in-process" if args.in_process else "") if args.dashboard else ""
    print(f"{args.config}, {args.steps} steps{shown}: worst robot's pose age p99 per run "
          + " / ".join(f"{w:.1f}" for w in worst) + " ms")


if __name__ == "__main__":
    main()
