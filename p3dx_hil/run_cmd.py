"""`p3dx-hil run [CONFIG]`: the formation experiment; with no CONFIG, two embedded emulated robots."""

from __future__ import annotations

import argparse
import signal
import sys
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Iterator

from drivers.clock import SimClock, WallClock
from p3dx_hil.recording import new_run_dir
from p3dx_hil.runconfig import default_config, load_run_config
from p3dx_hil.runner import Terminated, run_experiment


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("config", nargs="?", help="run config YAML (default: two embedded emulated robots)")
    parser.add_argument("--fast", action="store_true",
                        help="lock-step simulated time (embedded robots only): the same run in seconds")
    parser.add_argument("--out", type=Path, help="the run folder (default: runs/<timestamp>/)")
    parser.add_argument("--steps", type=int, help="override the number of 10 Hz ticks")
    parser.add_argument("--no-plot", action="store_true", help="do not draw the figure at the end")


def available_controllers() -> list[str]:
    from controllers.pretrained import SHIPPED

    return list(SHIPPED)


@contextmanager
def _sigterm_raises() -> Iterator[None]:
    """SIGTERM becomes an exception in the main thread, so the run stops its robots on the way out."""

    def handler(signum: int, frame: object) -> None:
        raise Terminated()

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(args: argparse.Namespace) -> int:
    from p3dx_hil.configfile import ConfigError
    from p3dx_hil.telemetry import Telemetry

    names = available_controllers()
    config = load_run_config(args.config, names) if args.config else default_config(names)
    if args.steps is not None:
        if args.steps < 1:
            raise ConfigError("--steps", "", args.steps, "an integer >= 1")
        config = replace(config, steps=args.steps)
    if args.fast and not all(r.embedded for r in config.robots):
        real = next(r for r in config.robots if not r.embedded)
        raise ConfigError(config.source, "robots", f"{real.name} on {real.port}",
                          "only embedded robots with --fast (real robots run in real time)")
    run_dir = args.out if args.out is not None else new_run_dir(config.record.out_dir)
    clock = SimClock() if args.fast else WallClock()
    display = Telemetry(stale_after=config.stale_after, safety_distance=config.safety_distance)
    try:
        with _sigterm_raises():
            result, _fleet = run_experiment(config, clock=clock, run_dir=run_dir, display=display)
    except Terminated:
        print(f"p3dx-hil run: terminated; robots stopped; records in {run_dir}", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"p3dx-hil run: interrupted; robots stopped; records in {run_dir}", file=sys.stderr)
        return 130
    if not args.no_plot:
        from p3dx_hil.plots import plot_run

        plot_run(result.run_dir)
    print(f"run folder: {result.run_dir}")
    print(f"stopped: {result.stop_reason} after {result.steps} of {config.steps} steps")
    if result.completed:
        return 0
    print(f"p3dx-hil run: error: run stopped early: {result.stop_reason}", file=sys.stderr)
    return 1
