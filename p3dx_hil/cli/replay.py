"""`p3dx-hil replay CAPTURE`: what a run saw, from a wire capture alone (no robot).

The capture's robot-to-host bytes go through the driver's codec, odometry and filter (`drivers.replay`).
A capture in a run folder (`<robot>.wire.jsonl`) takes that robot's start pose and filter noise from
the folder's config.yaml, so each printed row is a row of the run's ticks.csv: its filter redoes the steps
the row records (`<robot>.filter_steps`: each SIP taken, with the driver's stamp, and each instant the
filter was predicted to), and the summary gives the largest difference from the recorded poses (none but
float rounding: the same floats through the same code). A run folder older than those columns is lined
up by its marks and tick times instead (close, not exact); any other capture (AMRISim's, a probe's) prints
one row per SIP.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from p3dx_hil.record import CONFIG_YAML, TICKS_CSV

if TYPE_CHECKING:
    from drivers.replay import Replay
    from p3dx_hil.config.run import RunConfig
    from p3dx_hil.core.estimation import FilterNoise
    from p3dx_hil.record.ticks import RunTrace

# The codec, the config (numpy) and the filter (filterpy, scipy) are imported by the functions that replay:
# `replay --help` builds its parser from argparse alone.

COLUMNS = ("t", "seq", "x", "y", "theta", "v", "omega", "f_x", "f_y", "f_theta", "f_v", "f_omega",
           "true_x", "true_y", "true_theta")


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("capture", metavar="CAPTURE", type=Path, help="a wire capture (<robot>.wire.jsonl, JSON lines)")
    parser.add_argument("--config", type=Path, help="the run config (default: config.yaml beside the capture)")
    parser.add_argument("--robot", help="which robot of the config (default: the capture's)")
    parser.add_argument("--start", type=_pose, metavar="X,Y,TH", help="start pose, m and rad (default: the config's, or 0,0,0)")
    parser.add_argument("--subclass", choices=("p3dx", "p3dx-sh"), help="conversion factors (default: what the robot said)")
    parser.add_argument("--sips", action="store_true", help="one row per SIP even when the run's ticks are known")
    parser.add_argument("--csv", type=Path, metavar="OUT", help="write the rows to this CSV")
    parser.add_argument("--plot", type=Path, metavar="PNG", help="draw the trajectory and speeds to this figure")
    parser.add_argument("--quiet", action="store_true", help="no table, only the summary line")


def _pose(text: str) -> tuple[float, float, float]:
    try:
        x, y, th = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,TH (m, m, rad), got {text!r}") from None
    return x, y, th


def _run_config(args: argparse.Namespace) -> RunConfig | None:
    """The run's config, checked as any config, but for its controller: a replay needs none (a trained
    .npz may not be where the run folder's relative path points)."""
    path = args.config or args.capture.parent / CONFIG_YAML
    if args.config is None and not path.is_file():
        return None
    from p3dx_hil.config.file import load_yaml
    from p3dx_hil.config.run import parse_run_config

    data = load_yaml(path)  # a mapping, or one ConfigError line
    return parse_run_config({**data, "controller": "(not needed to replay)"}, str(path))


@dataclass
class Replayed:
    rows: list[dict[str, Any]]
    replay: Replay
    kind: str  # what a row is: "ticks" or "SIPs"
    off_by: tuple[float, float, float] | None = None  # max |replayed - recorded| x, y (m), theta (rad): exact ticks only


def rows(args: argparse.Namespace) -> Replayed:
    """The replayed rows, the replay, what the rows are, and (ticks redone exactly) how far from the records."""
    from drivers.capture import FIRST_READ, RUN_START, read_capture
    from drivers.errors import InputError
    from drivers.replay import replay_sips
    from p3dx_hil.config.run import RunConfig
    from p3dx_hil.record.ticks import read_ticks, robot_column

    capture = read_capture(args.capture, _note)
    config = _run_config(args)
    robot = args.robot or capture.header.get("robot")
    rc = None
    if config is not None:
        by_name = {r.name: r for r in config.robots}
        if robot not in by_name:
            raise InputError(f"{args.capture}: robot {robot!r} is not in {config.source} "
                             f"(use --robot one of {', '.join(by_name)})")
        rc = by_name[robot]
    start = args.start or (rc.start_pose if rc is not None else (0.0, 0.0, 0.0))
    replay = replay_sips(capture, start, args.subclass or (rc.subclass if rc is not None else None))
    ticks, kind = None, "SIPs"
    ticks_csv = args.capture.parent / TICKS_CSV
    run = not args.sips and RUN_START in capture.marks and ticks_csv.is_file()  # a run's capture, beside its ticks
    trace = read_ticks(ticks_csv, _note) if run else None
    from p3dx_hil.core.estimation import filter_noise  # the filter (filterpy) only when replaying: `--help` stays light
    from p3dx_hil.core.tracking import TICK_SLACK_S, replay_filter

    noise = filter_noise((config or RunConfig("", "", ())).filter)
    if trace is not None and robot_column(str(robot), "filter_steps") in trace.texts:
        return _ticks_redone(trace, str(robot), replay, noise, ticks_csv)
    if trace is not None:
        ticks = [capture.marks[RUN_START] + t for t in trace["t"].tolist()]
        kind = "ticks"
    states = replay_filter(replay.sips, noise, ticks, capture.marks.get(FIRST_READ))
    times, out = [s.received_at for s in replay.sips], []
    for n, (t, state) in enumerate(states):  # a tick shows the latest SIP read by then; else one row a SIP
        sip = replay.sips[bisect_right(times, t + TICK_SLACK_S) - 1] if ticks is not None else replay.sips[n]
        odo, truth = sip.odometry, replay.truths.get(sip.seq)
        true_pose = (truth.x, truth.y, truth.theta) if truth is not None else (math.nan, math.nan, math.nan)
        values = (t - capture.marks.get(RUN_START, 0.0), sip.seq, odo.x, odo.y, odo.theta,
                  odo.v, odo.omega, state.x, state.y, state.theta, state.v, state.omega, *true_pose)
        out.append(dict(zip(COLUMNS, values, strict=True)))
    return Replayed(out, replay, kind)


def _ticks_redone(trace: RunTrace, robot: str, replay: Replay, noise: FilterNoise, ticks_csv: Path) -> Replayed:
    """Each row of ticks.csv from its filter steps: the capture's SIPs through the run's filter, predicted to
    the instants the run predicted it to, in the run's order; compared with the row's filtered pose."""
    from drivers.errors import InputError
    from p3dx_hil.core.tracking import RobotTracker, parse_steps, replay_steps
    from p3dx_hil.record.ticks import robot_column

    column = robot_column(robot, "filter_steps")
    sips, tracker = {s.seq: s for s in replay.sips}, RobotTracker.of(robot, noise)
    recorded = [trace.robot(robot, f) for f in ("x", "y", "theta")]
    out, off = [], [0.0, 0.0, 0.0]
    for n, text in enumerate(trace.texts[column]):
        where = f"{ticks_csv}: row {n + 1}, column {column!r}"
        state = replay_steps(tracker, parse_steps(text, where), sips, where)
        sip = tracker.last
        if state is None or sip is None:
            raise InputError(f"{where}: no SIP taken by this row (expected SEQ@STAMP before the first instant)")
        diff = (state.x - recorded[0][n], state.y - recorded[1][n], math.remainder(state.theta - recorded[2][n], math.tau))
        off = [max(o, abs(d)) for o, d in zip(off, diff, strict=True)]
        odo, truth = sip.odometry, replay.truths.get(sip.seq)
        true_pose = (truth.x, truth.y, truth.theta) if truth is not None else (math.nan, math.nan, math.nan)
        values = (float(trace["t"][n]), sip.seq, odo.x, odo.y, odo.theta, odo.v, odo.omega,
                  state.x, state.y, state.theta, state.v, state.omega, *true_pose)
        out.append(dict(zip(COLUMNS, values, strict=True)))
    return Replayed(out, replay, "ticks", (off[0], off[1], off[2]))


def _note(text: str) -> None:
    print(f"p3dx-hil replay: {text}", file=sys.stderr)


def main(args: argparse.Namespace) -> int:
    replayed = rows(args)
    table, replay, kind = replayed.rows, replayed.replay, replayed.kind
    ident = replay.identity
    who = f"{ident.name} ({ident.subclass})" if ident else "no handshake in the capture"
    if not args.quiet:
        print(" ".join(f"{c:>9}" for c in COLUMNS))
        for row in table:
            print(" ".join(f"{row[c]:9.0f}" if c == "seq" else f"{row[c]:9.4f}" for c in COLUMNS))
    if args.csv is not None:
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, COLUMNS)
            writer.writeheader()
            writer.writerows(table)
    if args.plot is not None:
        plot_replay(table, args.plot, f"{args.capture.name}: {who}")
    sips, stats = replay.sips, replay.stats
    span = sips[-1].received_at - sips[0].received_at if len(sips) > 1 else 0.0
    rate = (len(sips) - 1) / span if span > 0 else 0.0
    last = sips[-1].odometry if sips else None
    end = f"; last odometry ({last.x:+.3f}, {last.y:+.3f}, {last.theta:+.3f})" if last else ""
    off = replayed.off_by
    exact = "" if off is None else f"; off the recorded filtered poses by at most {max(off[:2]):.1e} m, {off[2]:.1e} rad"
    print(f"{args.capture}: {who}, {len(sips)} SIPs at {rate:.1f} Hz, {stats.bad_checksum} bad checksums, "
          f"{len(table)} rows ({kind}){end}{exact}", file=sys.stderr if not args.quiet else sys.stdout)
    return 0


def plot_replay(table: Sequence[dict[str, Any]], path: Path, title: str) -> Path:
    """Odometry, filtered and (if any) true trajectory, and the speeds over time."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.5), dpi=100)
    ax, av = fig.subplots(1, 2)
    col = {c: [r[c] for r in table] for c in COLUMNS}
    ax.plot(col["x"], col["y"], label="odometry")
    ax.plot(col["f_x"], col["f_y"], "--", label="filtered")
    if any(math.isfinite(v) for v in col["true_x"]):
        ax.plot(col["true_x"], col["true_y"], ":", label="true (SIMSTAT)")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=title, aspect="equal")
    ax.legend()
    av.plot(col["t"], col["v"], label="v (m/s)")
    av.plot(col["t"], col["omega"], label="omega (rad/s)")
    av.set(xlabel="t (s)", title="measured speeds")
    av.legend()
    fig.tight_layout()
    fig.savefig(path)
    return path
