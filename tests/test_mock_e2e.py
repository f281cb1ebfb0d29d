"""The host driver (`drivers.robot.P3dx`) against the emulator, in lock-step on one SimClock."""

from __future__ import annotations

import pytest

from drivers.clock import SimClock
from drivers.robot import P3dx
from drivers.sip import Command
from mock_robot import Faults, Firmware, RobotSettings, inprocess


@pytest.mark.parametrize("faults", [Faults(), Faults(sip_stall=(3.0, 3.3))])
def test_three_robots_drive_and_all_stop_within_one_cycle(faults):
    clock = SimClock()
    firmwares = [Firmware(RobotSettings().numbered(i), clock, faults) for i in range(1, 4)]
    urls = [inprocess.register(f"e2e-{id(faults)}-{i}", fw) for i, fw in enumerate(firmwares)]
    try:
        robots = [P3dx(url, clock=clock, threaded=False) for url in urls]
        for robot in robots:
            robot.connect()
        for _ in range(50):
            for robot in robots:
                robot.set_velocity(0.2, 0.1)
                robot.poll()
            clock.sleep(0.1)
        assert all(fw.true_pose[0] > 0.5 for fw in firmwares)
        t_stop = clock.now()
        for robot in robots:
            robot.halt()
        for robot in robots:
            robot.close()
        for fw in firmwares:
            tail = [c.command for t, c in fw.commands(since=t_stop) if t <= t_stop + 0.1]
            assert [
                c for c in tail if c in (Command.VEL, Command.RVEL, Command.ENABLE, Command.CLOSE)
            ][:4] == [Command.VEL, Command.RVEL, Command.ENABLE, Command.CLOSE]
            assert fw.counters.watchdog_trips == 0
    finally:
        for i in range(3):
            inprocess.unregister(f"e2e-{id(faults)}-{i}")
