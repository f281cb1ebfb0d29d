"""`P3dx.on_sample`: the reader thread hands each new SIP to a consumer at once (the ROS node publishes its pose
from it, with no thread switch), outside the driver's lock so a command from another thread never waits for it;
an exception from it is a link fault, as any failure of the reader. The emulator over real TCP, on the wall clock."""

from __future__ import annotations

import threading

import pytest

from drivers.clock import WallClock
from drivers.robot import P3dx
from helpers import wait_until
from mock_robot.firmware import Firmware
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer


@pytest.fixture
def robot():
    server = TcpRobotServer(Firmware(RobotSettings(name="hook"), WallClock())).start()
    robot = P3dx(server.url, clock=WallClock(), sonar=False, place=False)
    robot.connect()
    yield robot
    robot.on_sample = None
    robot.close()
    server.stop()


def test_every_sip_reaches_the_hook_on_the_reader_thread_outside_the_lock(robot):
    seen: list[tuple[int, bool, bool]] = []

    def hook(sample) -> None:
        seen.append((sample.seq, threading.current_thread() is robot._thread, robot._lock._is_owned()))

    robot.on_sample = hook
    wait_until(lambda: len(seen) >= 5, what="five SIPs through the hook")
    robot.on_sample = None
    seqs = [seq for seq, _, _ in seen]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # each SIP once, none skipped
    assert all(on_reader and not locked for _, on_reader, locked in seen)


def test_an_exception_from_the_hook_is_a_link_fault(robot):
    def hook(_sample) -> None:
        raise RuntimeError("consumer broke")

    robot.on_sample = hook
    wait_until(lambda: robot.fault is not None, what="the fault")
    assert "consumer broke" in str(robot.fault)
