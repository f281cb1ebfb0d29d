"""`p3dx-hil replay CAPTURE`: what a run saw, from a wire capture alone (no robot).

The capture's robot-to-host bytes go through the driver's codec, odometry and filter (`drivers.replay`).
A capture in a run folder (`<robot>.wire.jsonl`) takes that robot's start pose and filter noise from
the folder's config.yaml, and the run's tick times from its marks, so each printed row is a row of the
run's ticks.csv; any other capture (AMRISim's, a probe's) prints one row per SIP.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from bisect import bisect_right
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from p3dx_hil.record import CONFIG_YAML, TICKS_CSV

if TYPE_CHECKING:
    from drivers.replay import Replay
    from p3dx_hil.config.run import RunConfig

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
    from p3dx_hil.config.file import load_yaml
    from p3dx_hil.config.run import parse_run_config

    path = args.config or args.capture.parent / CONFIG_YAML
    if args.config is None and not path.is_file():
        return None
    data = load_yaml(path)  # a mapping, or one ConfigError line
    return parse_run_config({**data, "controller": "(not needed to replay)"}, str(path))


def rows(args: argparse.Namespace) -> tuple[list[dict[str, Any]], Replay, str]:
    """The replayed rows, the replay, and what the rows are ("ticks" or "SIPs")."""
    from drivers.capture import FIRST_READ, RUN_START, read_capture
    from drivers.errors import InputError
    from drivers.replay import replay_sips
    from p3dx_hil.config.run import RunConfig
    from p3dx_hil.record.ticks import read_ticks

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
    if not args.sips and RUN_START in capture.marks and ticks_csv.is_file():
        ticks = [capture.marks[RUN_START] + t for t in read_ticks(ticks_csv, _note)["t"].tolist()]
        kind = "ticks"
    from p3dx_hil.core.estimation import filter_noise  # the filter (filterpy) only when replaying: `--help` stays light
    from p3dx_hil.core.tracking import TICK_SLACK_S, replay_filter

    noise = filter_noise(config) if config is not None else filter_noise(RunConfig("", "", ()))
    states = replay_filter(replay.sips, noise, ticks, capture.marks.get(FIRST_READ))
    times, out = [s.received_at for s in replay.sips], []
    for n, (t, state) in enumerate(states):  # a tick shows the latest SIP read by then; else one row a SIP
        sip = replay.sips[bisect_right(times, t + TICK_SLACK_S) - 1] if ticks is not None else replay.sips[n]
        odo, truth = sip.odometry, replay.truths.get(sip.seq)
        true_pose = (truth.x, truth.y, truth.theta) if truth is not None else (math.nan, math.nan, math.nan)
        values = (t - capture.marks.get(RUN_START, 0.0), sip.seq, odo.x, odo.y, odo.theta,
                  odo.v, odo.omega, state.x, state.y, state.theta, state.v, state.omega, *true_pose)
        out.append(dict(zip(COLUMNS, values, strict=True)))
    return out, replay, kind


def _note(text: str) -> None:
    print(f"p3dx-hil replay: {text}", file=sys.stderr)


def main(args: argparse.Namespace) -> int:
    table, replay, kind = rows(args)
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
    print(f"{args.capture}: {who}, {len(sips)} SIPs at {rate:.1f} Hz, {stats.bad_checksum} bad checksums, "
          f"{len(table)} rows ({kind}){end}", file=sys.stderr if not args.quiet else sys.stdout)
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
