"""`p3dx-hil run [CONFIG]`: the formation experiment; with no CONFIG, two embedded emulated robots."""

from __future__ import annotations

import argparse
import signal
import sys
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any, Iterator

from drivers.clock import Clock, SimClock, WallClock
from p3dx_hil.configfile import ConfigError
from p3dx_hil.recording import new_run_dir
from p3dx_hil.runconfig import RunConfig, default_config, load_run_config
from p3dx_hil.runner import Terminated, run_experiment


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("config", nargs="?", help="run config YAML (default: two embedded emulated robots)")
    parser.add_argument("--fast", action="store_true",
                        help="lock-step simulated time (embedded robots only): the same run in seconds")
    parser.add_argument("--out", type=Path, help="the run folder (default: runs/<timestamp>/)")
    parser.add_argument("--steps", type=int, help="override the number of 10 Hz ticks")
    parser.add_argument("--no-plot", action="store_true", help="do not draw the figure at the end")
    add_capture_option(parser)


def add_capture_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--capture", action=argparse.BooleanOptionalAction, default=None,
                        help="record every link's raw bytes into <robot>.wire.jsonl in the run folder "
                             "(default: record.capture, auto = every robot that is not embedded)")


def with_capture(config: RunConfig, capture: bool | None) -> RunConfig:
    """The config with `--capture`/`--no-capture` applied, if given."""
    return config if capture is None else replace(config, record=replace(config.record, capture=capture))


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
    names = available_controllers()
    config = load_run_config(args.config, names) if args.config else default_config(names)
    config = with_capture(with_steps(config, args.steps), args.capture)
    if args.fast and not all(r.embedded for r in config.robots):
        real = next(r for r in config.robots if not r.embedded)
        raise ConfigError(config.source, "robots", f"{real.name} on {real.port}",
                          "only embedded robots with --fast (real robots run in real time)")
    run_dir = args.out if args.out is not None else new_run_dir(config.record.out_dir)
    return run_and_report("run", "robots", config, run_dir, SimClock() if args.fast else WallClock(),
                          plot=not args.no_plot)


def with_steps(config: RunConfig, steps: int | None) -> RunConfig:
    """The config with `--steps` applied, if given."""
    if steps is None:
        return config
    if steps < 1:
        raise ConfigError("--steps", "", steps, "an integer >= 1")
    return replace(config, steps=steps)


def run_and_report(command: str, robots: str, config: RunConfig, run_dir: Path, clock: Clock, *, plot: bool,
                   **run: Any) -> int:
    """Run with live telemetry, SIGTERM made an exception; draw the figure; say how it ended.

    Exit codes: 0 completed, 1 stopped early, 130 Ctrl-C, 143 SIGTERM (the robots stopped in every case).
    """
    from p3dx_hil.telemetry import Telemetry

    display = Telemetry(stale_after=config.stale_after, safety_distance=config.safety_distance,
                        battery_warn=config.safety.battery_warn)
    try:
        with _sigterm_raises():
            result, _fleet = run_experiment(config, clock=clock, run_dir=run_dir, listeners=[display], **run)
    except Terminated:
        print(f"p3dx-hil {command}: terminated; {robots} stopped; records in {run_dir}", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"p3dx-hil {command}: interrupted; {robots} stopped; records in {run_dir}", file=sys.stderr)
        return 130
    if plot:
        from p3dx_hil.plots import plot_run

        plot_run(result.run_dir)
    print(f"run folder: {result.run_dir}")
    print(f"stopped: {result.stop_reason} after {result.steps} of {config.steps} steps")
    if result.completed:
        return 0
    print(f"p3dx-hil {command}: error: run stopped early: {result.stop_reason}", file=sys.stderr)
    return 1
