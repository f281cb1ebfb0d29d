"""`P3dx`'s requests of a RosAria user: the motors on and off (held off, not re-ENABLEd), the sonar
switch, the calibration commands; in lock-step against the emulator."""

from __future__ import annotations

import itertools

import pytest

from drivers.clock import SimClock
from drivers.errors import InputError
from drivers.robot import MOTORS_GIVE_UP_S, P3dx
from drivers.sip import Command
from mock_robot import Firmware, RobotSettings, inprocess

_names = itertools.count()


@pytest.fixture
def robot():
    """A connected unthreaded P3dx on an emulated robot with sonar (every disc reads 1500 mm); (robot,
    firmware, clock)."""
    clock = SimClock()
    firmware = Firmware(RobotSettings(name="Req", sonar_range_mm=1500), clock)
    name = f"requests-{next(_names)}"
    robot = P3dx(inprocess.register(name, firmware), clock=clock, threaded=False)
    robot.connect()
    yield robot, firmware, clock
    robot.close()
    inprocess.unregister(name)


def run_for(robot: P3dx, clock: SimClock, seconds: float) -> None:
    for _ in range(int(round(seconds / 0.1))):
        clock.sleep(0.1)
        robot.poll()


def test_motors_off_on_request_stay_off_and_come_back_standing(robot):
    robot, firmware, clock = robot
    robot.set_velocity(0.3, 0.0)
    run_for(robot, clock, 1.0)
    assert firmware.velocity[0] > 100  # mm/s: driving
    robot.set_motors(False)
    enables = len(firmware.commands(Command.ENABLE))
    run_for(robot, clock, MOTORS_GIVE_UP_S + 1.0)  # longer than a fault would take to be declared
    assert not robot.latest.sip.motors_enabled and robot.motors_held_off
    assert len(firmware.commands(Command.ENABLE)) == enables  # not ENABLEd again behind the user's back
    assert robot.health.state == "ok" and robot.fault is None
    assert firmware.velocity == (0.0, 0.0)
    robot.set_motors(True)
    run_for(robot, clock, 1.0)
    assert robot.latest.sip.motors_enabled and not robot.motors_held_off
    assert firmware.velocity == (0.0, 0.0)  # the command before the stop does not resume


def test_sonar_switches_on_and_off(robot):
    robot, _, clock = robot
    run_for(robot, clock, 0.3)
    assert robot.latest.sip.sonars == ()  # off after connect: nothing here asked for it
    robot.set_sonar(True)
    run_for(robot, clock, 0.3)
    assert len(robot.latest.sip.sonars) == 16 and {r for _, r in robot.latest.sip.sonars} == {1500}
    robot.set_sonar(False)
    run_for(robot, clock, 0.3)
    assert robot.latest.sip.sonars == ()


def test_calibration_commands_go_out_and_nothing_else_does(robot):
    robot, firmware, _ = robot
    robot.calibrate(Command.TICKSMM, 130)
    robot.calibrate(Command.DRIFTFACTOR, -12)
    robot.calibrate(Command.REVCOUNT, 32550)
    got = [(c.command, c.int_arg()) for _, c in firmware.commands() if c.command in (93, 89, 88)]
    assert got == [(93, 130), (89, -12), (88, 32550)]
    with pytest.raises(InputError):
        robot.calibrate(Command.VEL, 100)  # motion goes through the clamp only
