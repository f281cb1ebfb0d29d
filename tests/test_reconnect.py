"""Reconnect after a link fault, against the emulator: a TCP link that drops, and a USB adapter that is
unplugged and comes back under another device behind the same `/dev/serial/by-id`-style link."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from drivers.errors import LinkFault
from drivers.robot import P3dx
from drivers.sip import Command
from helpers import wait_until
from mock_robot import Firmware, RobotSettings
from mock_robot.faults import Faults
from mock_robot.pty import PtyRobot
from mock_robot.tcp import TcpRobotServer


def states_until(robot: P3dx, condition, timeout: float = 15.0) -> list[str]:
    """The distinct link states seen, in order, until `condition()`."""
    seen: list[str] = []
    deadline = time.monotonic() + timeout
    while not condition():
        state = robot.health.state
        if not seen or seen[-1] != state:
            seen.append(state)
        assert time.monotonic() < deadline, f"condition not met in time; states {seen}"
        time.sleep(0.01)
    return seen


def test_a_dropped_tcp_link_is_reconnected_with_the_pose_kept_and_the_robot_stopped():
    firmware = Firmware(RobotSettings(name="tcp"), faults=Faults(disconnect_at=1.5, disconnect_for=1.0))
    with TcpRobotServer(firmware) as server, P3dx(server.url, reconnect_for=10.0) as robot:
        robot.wait_sample()
        robot.set_velocity(0.2, 0.0)
        wait_until(lambda: robot.latest.odometry.v > 0.15, timeout=10)
        before = robot.latest
        while robot.health.state == "ok":  # the last pose of the old session
            before = robot.latest
            time.sleep(0.005)
        seen = states_until(robot, lambda: robot.reconnects == 1 and robot.health.state == "ok")
        assert seen[0] in ("fault", "reconnecting") and "reconnecting" in seen and firmware.counters.sessions == 2
        after = robot.latest
        assert after.seq > before.seq and before.odometry.x > 0.1
        # continuous: the new session starts where the old one left off (less the stop it made unseen)
        assert math.hypot(after.odometry.x - before.odometry.x, after.odometry.y - before.odometry.y) < 0.1
        with pytest.raises(LinkFault):
            P3dx(server.url).connect()  # the robot serves one client: ours holds it again
        since = firmware.clock.now()
        wait_until(lambda: firmware.commands(Command.VEL, since))
        assert all(c.int_arg() == 0 for _, c in firmware.commands(Command.VEL, since))  # not resumed
        x_stopped = robot.latest.odometry.x
        robot.set_velocity(0.2, 0.0)  # the caller decides to move again
        wait_until(lambda: robot.latest.odometry.x > x_stopped + 0.05, timeout=10)


@pytest.fixture
def by_id(tmp_path: Path) -> Path:
    return tmp_path / "usb-Prolific_Technology_Inc._USB-Serial_Controller-if00-port0"


def replug(by_id: Path, name: str) -> PtyRobot:
    """A robot on a fresh pty (a new /dev/pts number), the stable link pointing at it."""
    robot = PtyRobot(Firmware(RobotSettings(name=name))).start()
    by_id.unlink(missing_ok=True)
    by_id.symlink_to(robot.path)
    return robot


def test_an_unplugged_adapter_is_reopened_by_its_stable_name(by_id):
    first = replug(by_id, "plug")
    robot = P3dx(str(by_id), reconnect_for=10.0)
    try:
        robot.connect()
        robot.wait_sample()
        first.stop()  # unplugged: the device node goes away
        wait_until(lambda: robot.health.state == "reconnecting", timeout=10)
        second = replug(by_id, "plug")  # perhaps another /dev/pts number: the stable link is what is reopened
        wait_until(lambda: robot.reconnects == 1 and robot.health.state == "ok", timeout=10)
        assert robot.identity.name == "plug" and second.firmware.counters.sessions == 1
        assert robot.baud == 38400  # each session starts at the FLASH 9600 and switches again
        robot.close()
        assert second.firmware.commands(Command.CLOSE)
        second.stop()
    finally:
        robot.close()


def test_a_different_robot_behind_the_port_is_refused(by_id):
    first = replug(by_id, "alpha")
    with P3dx(str(by_id), reconnect_for=10.0) as robot:
        robot.wait_sample()
        first.stop()
        other = replug(by_id, "beta")
        wait_until(lambda: robot.health.state == "fault", timeout=10)
        assert "a different robot answered after reconnecting: 'beta'" in robot.health.fault
        wait_until(lambda: other.firmware.commands(Command.CLOSE), timeout=10)
        assert not other.firmware.commands(Command.ENABLE)  # it was never enabled
        other.stop()


def test_it_gives_up_after_the_time_allowed(by_id):
    first = replug(by_id, "gone")
    with P3dx(str(by_id), reconnect_for=1.0) as robot:
        robot.wait_sample()
        first.stop()
        wait_until(lambda: robot.health.state == "fault", timeout=10)
        assert "gave up reconnecting after 1 s" in robot.health.fault
        with pytest.raises(LinkFault):
            robot.set_velocity(0.1, 0.0)


def test_closing_while_reconnecting_never_enables_the_robot_that_comes_back(by_id):
    first = replug(by_id, "late")
    robot = P3dx(str(by_id), reconnect_for=30.0)
    robot.connect()
    robot.wait_sample()
    first.stop()
    wait_until(lambda: robot.health.state == "reconnecting", timeout=10)
    robot.close()
    late = replug(by_id, "late")
    time.sleep(2.0)  # longer than the back-off: a reader still trying would have synced by now
    assert late.firmware.counters.sessions == 0 and not late.firmware.commands(Command.ENABLE)
    late.stop()


def test_lock_step_a_silent_link_is_reconnected_on_request_and_the_pose_carries_over():
    """In-process on a SimClock: the link goes quiet for 3 s (stale, no error); the caller asks."""
    from drivers.clock import SimClock
    from mock_robot import inprocess

    clock = SimClock()
    firmware = Firmware(RobotSettings(name="quiet"), clock, faults=Faults(disconnect_at=2.0, disconnect_for=3.0))
    url = inprocess.register("reconnect-lockstep", firmware)
    try:
        robot = P3dx(url, clock=clock, threaded=False, start_pose=(1.0, 2.0, 0.5))
        robot.connect()
        robot.wait_sample()
        while not robot.stale:
            robot.set_velocity(0.3, 0.0)
            clock.sleep(0.1)
            robot.poll()
        before = robot.latest.odometry
        started = clock.now()
        robot.reconnect(within=10.0)  # retries with back-off until the robot answers again
        assert robot.reconnects == 1 and clock.now() - started >= 1.0
        for _ in range(5):
            clock.sleep(0.1)
            robot.poll()
        assert robot.health.state == "ok"
        after = robot.latest.odometry
        assert math.hypot(after.x - before.x, after.y - before.y) < 0.1 and after.v == 0.0  # continuous, stopped
        assert before.x > 1.2  # it had driven from its start pose before the link went quiet
        robot.close()
    finally:
        inprocess.unregister("reconnect-lockstep")
