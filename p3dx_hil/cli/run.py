"""`p3dx-hil run [CONFIG]`: the formation experiment; with no CONFIG, two embedded emulated robots."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from p3dx_hil.cli.options import add_run_options

if TYPE_CHECKING:
    from drivers.clock import Clock
    from p3dx_hil.config.run import RunConfig

# The run's modules (the runner, and through it the filter: filterpy and scipy, ~0.9 s) are imported by `main`
# and `run_and_report`, not here: `run --help` builds its parser from argparse alone.


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("config", nargs="?", help="run config YAML, e.g. configs/run/*.yaml (default: two embedded "
                        "emulated robots, p3dx_hil/configs/two_robot_embedded.yaml)")
    parser.add_argument("--fast", action="store_true",
                        help="lock-step simulated time (embedded robots only): the same run in seconds")
    add_run_options(parser, "runs/<timestamp>/")


def main(args: argparse.Namespace) -> int:
    from drivers.clock import SimClock, WallClock
    from p3dx_hil.cli.options import available_controllers, with_options
    from p3dx_hil.config.file import ConfigError
    from p3dx_hil.config.run import default_config, load_run_config
    from p3dx_hil.record.folder import new_run_dir

    names = available_controllers()
    config = with_options(load_run_config(args.config, names) if args.config else default_config(names), args)
    if args.fast and not all(r.embedded for r in config.robots):
        real = next(r for r in config.robots if not r.embedded)
        raise ConfigError(config.source, "robots", f"{real.name} on {real.port}",
                          "only embedded robots with --fast (real robots run in real time)")
    run_dir = args.out or new_run_dir(config.record.out_dir, where=f"{config.source}: record.out_dir")
    return run_and_report("run", "robots", config, run_dir, SimClock() if args.fast else WallClock(),
                          plot=not args.no_plot, ros=args.ros)


def run_and_report(command: str, robots: str, config: RunConfig, run_dir: Path, clock: Clock, *, plot: bool,
                   ros: bool = False, **run: Any) -> int:
    """Run with live telemetry (and on ROS 1 with `ros`, after the recorder); draw the figure; say how it ended.

    Exit codes: 0 completed, 1 stopped early (a full disk too), 130 / 143 / 129 SIGINT / SIGTERM / SIGHUP (the
    `p3dx_hil.cli` guard makes each signal an exception; the robots stopped in every case).
    """
    from drivers.errors import InputError
    from p3dx_hil.cli import signalled
    from p3dx_hil.compose.runner import run_experiment
    from p3dx_hil.core.signals import Terminated
    from p3dx_hil.output.display import live_telemetry
    from p3dx_hil.record.folder import RecordFault

    listeners: list[Any] = []
    if ros:  # before any robot connects: no rospy or no master is one line
        listeners.append(ros_listener(config))
    # on a terminal the dashboard's own process: closed (its final frame drawn, this process's prints its own
    # again) before any line below is said, however the run ended
    display = live_telemetry(config.stale_after, config.safety_distance, config.safety.battery_warn)
    try:
        try:
            result, _fleet = run_experiment(config, clock=clock, run_dir=run_dir, listeners=[display, *listeners],
                                            **run)
        finally:
            display.close(None, "")
    except (KeyboardInterrupt, Terminated) as exc:
        return signalled(command, exc, f"{robots} stopped; records in {run_dir}")
    except RecordFault as exc:  # a full disk: what was written is readable up to the fault
        print(f"p3dx-hil {command}: error: {exc}; {robots} stopped", file=sys.stderr)
        return 1
    if plot:
        from p3dx_hil.output.plots import plot_run

        try:
            plot_run(result.run_dir)
        except InputError as exc:  # the run is recorded: say so, and how it ended
            print(f"p3dx-hil {command}: {exc}", file=sys.stderr)
    print(f"run folder: {result.run_dir}")
    print(f"stopped: {result.stop_reason} after {result.steps} of {config.steps} steps")
    if result.completed:
        return 0
    print(f"p3dx-hil {command}: error: run stopped early: {result.stop_reason}", file=sys.stderr)
    return 1



def ros_listener(config: RunConfig) -> Any:
    """`--ros`: this process as the ROS 1 node /p3dx_hil and the listener that publishes the run."""
    try:
        from p3dx_hil.ros.listener import RosListener, start_node
    except ImportError as exc:
        from p3dx_hil.cli.ros import INSTALL
        from p3dx_hil.config.file import MissingExtra

        raise MissingExtra(f"--ros: {INSTALL} ({exc})") from exc
    start_node()
    return RosListener([r.name for r in config.robots], config.look_ahead)
