"""`p3dx-hil agent CONFIG --robot NAME`: this laptop's agent of a formation spread over several laptops.

Every laptop runs the same config with its own `--robot`. The agent connects only its robot, listens
on the robot's endpoint under `agents.endpoints`, connects to the others', and each tick publishes its
filtered state, `e_i` and `u_i` and reads theirs. It stops its robot on any stop cause of its own, when
another agent stops, when one falls silent for `agents.peer_timeout`, or when one runs another policy,
and the others then stop theirs; the first agent to finish its steps ends the run for all. Each agent
records its own run folder, with the whole team in it.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from p3dx_hil.cli.options import add_run_options

if TYPE_CHECKING:
    from p3dx_hil.config.run import RunConfig

# The run's modules are imported by `main` (as `run`'s): `agent --help` builds its parser from argparse alone.


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("config", help="run config YAML with an agents section naming every robot's endpoint "
                        "(configs/run/two_robot_agents.yaml)")
    parser.add_argument("--robot", required=True, help="the robot of this laptop (a name under robots)")
    add_run_options(parser, "runs/<timestamp>-<robot>/")


def endpoints(config: RunConfig, robot: str) -> tuple[list[str], list[str]]:
    """(listen, connect): this robot's endpoint, and every other robot's. Refuses a config without them."""
    from p3dx_hil.config.file import ConfigError

    names = [r.name for r in config.robots]
    if robot not in names:
        raise ConfigError(config.source, "robots", f"no robot named {robot!r}", "--robot one of " + ", ".join(names))
    table = dict(config.agents.endpoints)
    missing = [n for n in names if n not in table]
    if missing:
        raise ConfigError(config.source, f"agents.endpoints.{missing[0]}", "nothing (key missing)",
                          "a Zenoh endpoint for every robot, like tcp/192.168.1.12:7447")
    return [table[robot]], [table[n] for n in names if n != robot]


def main(args: argparse.Namespace) -> int:
    from drivers.clock import WallClock
    from p3dx_hil.agents.protocol import Part
    from p3dx_hil.agents.transport import ZenohTransport
    from p3dx_hil.cli.options import available_controllers, with_options
    from p3dx_hil.cli.run import run_and_report
    from p3dx_hil.config.run import load_run_config
    from p3dx_hil.record.folder import new_run_dir

    config = with_options(load_run_config(args.config, available_controllers()), args)
    listen, connect = endpoints(config, args.robot)
    run_dir = args.out or new_run_dir(config.record.out_dir, f"-{args.robot}", f"{config.source}: record.out_dir")
    clock = WallClock()
    transport = ZenohTransport(args.robot, clock, prefix=config.agents.key_prefix, listen=listen, connect=connect)
    try:
        return run_and_report("agent", args.robot, config, run_dir, clock, plot=not args.no_plot,
                              ros=args.ros, part=Part.agent(args.robot, transport))
    finally:
        transport.close()
