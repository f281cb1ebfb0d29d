"""How old the pose each command came from is, with each robot's command on its own SIP (`cycle: sip`) and
with every command on the loop's timer (`cycle: timer`); and the spacing each keeps.

    python benchmarks/bench_pose_age.py [--runs 2] [--steps 500] [--config p3dx_hil/configs/two_robot_embedded.yaml] [--quick]

Real time: the config's embedded robots (AMRISim's response in the shipped config) are TCP emulators on
loopback, each SIP stamped by the emulator as it left (`Firmware.sip_sent`). For every command: its age from
the driver's stamp of the SIP it came from (the `<robot>.pose_age_s` of ticks.csv) and from the emulator's
(that plus the socket and the reader thread). Prints, per cycle and robot, the median, p99 and max over all
runs, then the separation error after the settle step (RMS and max, cm; filtered and true) of each run.

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: one run of 10 steps a cycle; the same lines printed.
"""

from __future__ import annotations

import argparse
import bisect
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

from drivers.clock import WallClock
from p3dx_hil.compose.runner import run_experiment
from p3dx_hil.config.run import load_run_config
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.loop import Experiment
from p3dx_hil.core.snapshot import TickSnapshot

QUICK = {"runs": 1, "steps": 10}  # --quick


class Stamps(Listener):
    """Every new command of every local robot: (robot, commanded at, the driver's stamp of its SIP)."""

    def __init__(self) -> None:
        self.experiment: Experiment | None = None
        self.commands: list[tuple[str, float, float]] = []
        self._last: dict[str, float] = {}  # each robot's last command recorded

    def on_tick(self, tick: TickSnapshot) -> None:
        assert self.experiment is not None
        for r in self.experiment.robots:
            if np.isfinite(r.commanded_at) and self._last.get(r.name) != r.commanded_at:
                self._last[r.name] = r.commanded_at
                self.commands.append((r.name, r.commanded_at, r.pose_stamp))


def one_run(config, out: Path) -> tuple[dict[str, list[tuple[float, float]]], dict]:
    stamps = Stamps()
    result, fleet = run_experiment(config, clock=WallClock(), run_dir=out, listeners=[stamps],
                                   on_start=lambda e: setattr(stamps, "experiment", e))
    ages: dict[str, list[tuple[float, float]]] = {}
    for name, at, stamp in stamps.commands:
        sent = list(fleet.robots[name].firmware.sip_sent)
        i = bisect.bisect_right(sent, stamp) - 1  # the last SIP the emulator sent before the driver stamped it
        ages.setdefault(name, []).append((at - stamp, at - sent[i] if i >= 0 else np.nan))
    return ages, result.summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--config", default="p3dx_hil/configs/two_robot_embedded.yaml")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    base = load_run_config(args.config)
    for cycle in ("timer", "sip"):
        config = replace(base, steps=args.steps, cycle=cycle, record=replace(base.record, mcap=False))
        ages: dict[str, list[tuple[float, float]]] = {}
        spacing = []
        with TemporaryDirectory() as tmp:
            for k in range(args.runs):
                run_ages, summary = one_run(config, Path(tmp) / f"run{k}")
                for name, rows in run_ages.items():
                    ages.setdefault(name, []).extend(rows)
                spacing.append((summary["separation_error"].get(f"after_step_{config.settle_step}"),
                                summary.get("true_separation_error", {}).get(f"after_step_{config.settle_step}")))
        print(f"cycle: {cycle} ({args.runs} real-time runs of {args.steps} steps, {Path(args.config).name})")
        for name, rows in ages.items():
            a = np.array(rows) * 1e3
            for col, what in ((0, "driver's stamp"), (1, "emulator's stamp")):
                x = a[:, col][np.isfinite(a[:, col])]
                print(f"  {name} pose age from the {what:16s}: median {np.median(x):5.1f} ms, "
                      f"p99 {np.percentile(x, 99):5.1f} ms, max {x.max():5.1f} ms ({x.size} commands)")
        for k, (filtered, true) in enumerate(spacing):
            if filtered is None or filtered.get("rms_m") is None:
                continue  # a run no longer than the settle step
            line = f"  run {k}: separation error after the settle step: filtered RMS {filtered['rms_m'] * 100:.2f} cm, " \
                   f"max {filtered['max_m'] * 100:.2f} cm"
            if true and true.get("rms_m") is not None:
                line += f"; true RMS {true['rms_m'] * 100:.2f} cm, max {true['max_m'] * 100:.2f} cm"
            print(line)


if __name__ == "__main__":
    main()
