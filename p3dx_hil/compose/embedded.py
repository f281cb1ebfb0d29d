"""Emulated robots a run starts itself (`port: embedded`), so the experiment needs no hardware.

In lock-step (`SimClock`) each robot is an in-process `p3dxsim://` link stepped by the clock; in real
time each is a TCP server on a free loopback port, so the driver talks to it through real sockets.
The emulated robots identify as simulators (CONFIG serial "SIM") and answer SIM_SET_POSE and SIM_STAT as
AMRISim does, so a run on them takes the simulator's path: the driver puts each at its start pose and
records its true pose. The odometry starts at the firmware origin; the run's world frame places it at
the configured start pose (the driver's odometry does that). `true_world_pose` is the truth in the
run's world frame, also for a robot told `simulator: false` (mapped from its start frame).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from drivers.clock import Clock
from drivers.sip import Command
from mock_robot import inprocess
from mock_robot.firmware import Firmware
from mock_robot.response import RESPONSE_PROFILES
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer
from p3dx_hil.config.run import RobotEntry, RunConfig

_run_ids = itertools.count(1)
# Commands (and SIP timings) each embedded robot keeps for tests and tools to read: 2.5 minutes of a run
# at 10 Hz (a VEL and an RVEL a tick), the longest run a test reads whole (900 ticks) with room to spare.
# The emulator's own default (100 000) would grow a long run's memory by ~25 MB a robot.
LOG_LIMIT = 3000


@dataclass
class EmbeddedRobot:
    config: RobotEntry
    firmware: Firmware
    url: str
    server: Any = None

    def true_world_pose(self) -> tuple[float, float, float]:
        """Where the robot really is, in the run's world frame."""
        if self.firmware.commands(Command.SIM_SET_POSE):  # the driver put it there: the world is the run's
            return self.firmware.true_pose
        return self._to_world(*self.firmware.true_pose)

    def _to_world(self, x: float, y: float, th: float) -> tuple[float, float, float]:
        sx, sy, sth = self.config.start_pose
        c, s = math.cos(sth), math.sin(sth)
        return sx + c * x - s * y, sy + s * x + c * y, sth + th


@dataclass
class EmbeddedFleet:
    """The embedded robots of one run, by robot name; `stop()` takes them all down."""

    robots: dict[str, EmbeddedRobot] = field(default_factory=dict)

    def url(self, name: str) -> str:
        return self.robots[name].url

    def stop(self) -> None:
        for robot in self.robots.values():
            if robot.server is not None:
                robot.server.stop()
            else:
                inprocess.unregister(robot.url.split("://", 1)[1])

    def __enter__(self) -> EmbeddedFleet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_embedded(
    config: RunConfig, clock: Clock, faults: dict[str, Any] | None = None, only: Sequence[str] | None = None
) -> EmbeddedFleet:
    """Start an emulator for every `embedded` robot of the config (of those in `only`), on `clock`."""
    fleet = EmbeddedFleet()
    run_id = next(_run_ids)
    emu = config.emulator
    response = RESPONSE_PROFILES[emu.response]
    if emu.dead_time_ms is not None:
        response = response.with_dead_time(emu.dead_time_ms)
    try:
        for i, rc in enumerate(config.robots):
            if not rc.embedded or (only is not None and rc.name not in only):
                continue
            settings = RobotSettings(
                name=f"Emulated-{rc.name}",
                subclass=rc.subclass or "p3dx",
                serial="SIM",  # a simulator, as ARIA tells one: it answers SIM_SET_POSE and SIM_STAT
                encoder_noise=emu.encoder_noise_std,
                slip=emu.slip,
                seed=emu.seed * 1000 + i,
                response=response,
            )
            kwargs = {"faults": faults[rc.name]} if faults and rc.name in faults else {}
            firmware = Firmware(settings, clock, **kwargs, log_limit=LOG_LIMIT)
            if clock.simulated:
                name = f"run{run_id}-{rc.name}"
                inprocess.register(name, firmware)
                fleet.robots[rc.name] = EmbeddedRobot(rc, firmware, f"p3dxsim://{name}")
            else:
                server = TcpRobotServer(firmware, host="127.0.0.1", port=0)
                server.start()
                fleet.robots[rc.name] = EmbeddedRobot(rc, firmware, server.url, server)
    except BaseException:
        fleet.stop()
        raise
    return fleet
