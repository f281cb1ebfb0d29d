"""A noisy serial line (issue 19): a relay between the pty emulator and the driver that loses chosen
packets or flips, drops and inserts bytes at a seeded rate. No lost ENABLE leaves a robot disabled,
no lost stop leaves it driving, no lost OPEN or HOSTBAUD leaves the connect thrashing."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import pytest
import yaml
from noise_relay import NoiseRelay

from drivers.errors import LinkFault
from drivers.robot import STOP_PACKETS, P3dx
from drivers.sip import Command, encode_command
from helpers import wait_until
from mock_robot import Firmware, RobotSettings
from mock_robot.firmware import State
from mock_robot.pty import PtyRobot
from p3dx_hil import cli

ROOT = Path(__file__).resolve().parents[1]
ENABLE = encode_command(Command.ENABLE, 1)
OPEN = encode_command(Command.OPEN, 1)
HOSTBAUD = encode_command(Command.HOSTBAUD, 2)  # to 38400
STOP = b"".join(STOP_PACKETS)


def drive(robot: P3dx, seconds: float, v: float = 0.2) -> None:
    for _ in range(round(seconds / 0.1)):
        robot.set_velocity(v, 0.0)
        time.sleep(0.1)


def test_a_lost_enable_is_sent_again_until_the_sips_report_the_motors_on():
    firmware = Firmware(RobotSettings(name="enable"))
    with PtyRobot(firmware) as robot_end, NoiseRelay(robot_end.path, lose={ENABLE: 1}) as line:
        with P3dx(line.path) as robot:
            robot.wait_sample()
            drive(robot, 1.0)
            assert line.lost == [ENABLE]  # the first ENABLE never reached the robot
            assert firmware.motors_enabled and robot.latest.sip.motors_enabled and firmware.true_pose[0] > 0.05


def test_motors_that_stay_disabled_are_a_fault_naming_the_robot():
    firmware = Firmware(RobotSettings(name="disabled"))
    with PtyRobot(firmware) as robot_end, NoiseRelay(robot_end.path, lose={ENABLE: 1000}) as line:
        robot = P3dx(line.path, name="r1")
        robot.connect()
        wait_until(lambda: robot.fault is not None, timeout=5.0, what="the motors fault")
        assert str(robot.fault).startswith("motors of r1 not enabled: its SIPs report them off ")
        assert len(line.lost) >= 3  # ENABLE was sent again (every 0.2 s), every time lost
        with pytest.raises(LinkFault, match="motors of r1 not enabled"):
            robot.set_velocity(0.2, 0.0)
        robot.close()
    assert firmware.true_pose == (0.0, 0.0, 0.0)


def test_a_run_whose_robot_stays_disabled_stops_and_says_which(tmp_path, capsys):
    firmwares = [Firmware(RobotSettings(name=f"pty{i}")) for i in range(2)]
    with PtyRobot(firmwares[0]) as end0, PtyRobot(firmwares[1]) as end1, \
            NoiseRelay(end0.path) as line0, NoiseRelay(end1.path, lose={ENABLE: 1000}) as line1:
        config = yaml.safe_load((ROOT / "p3dx_hil" / "configs" / "two_robot_embedded.yaml").read_text())
        for robot, line in zip(config["robots"], (line0, line1), strict=True):
            robot["port"] = line.path
        (tmp_path / "run.yaml").write_text(yaml.safe_dump(config))
        assert cli.main(["run", str(tmp_path / "run.yaml"), "--out", str(tmp_path / "run"), "--no-plot"]) == 1
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert "motors of r1 not enabled" in summary["stop_reason"]
    events = (tmp_path / "run" / "events.log").read_text()
    assert "motors of r1 not enabled" in events and "r0: stop confirmed" in events and "r1: stop confirmed" in events
    assert firmwares[0].state is State.NOSYNC and not firmwares[0].motors_enabled


def test_a_lost_stop_is_sent_again_until_the_robot_shows_it_took_it():
    firmware = Firmware(RobotSettings(name="stop"))
    with PtyRobot(firmware) as robot_end, NoiseRelay(robot_end.path, lose={STOP: 1}) as line:
        robot = P3dx(line.path)
        robot.connect()
        robot.wait_sample()
        drive(robot, 0.5, v=0.3)
        robot.close()
        assert line.lost == [STOP]  # the first stop never reached the robot; the next did, before the port closed
        assert firmware.state is State.NOSYNC and not firmware.motors_enabled
        assert re.search(r"stop confirmed: .* after [2-9] stop", robot.stop_report or ""), robot.stop_report


def test_a_lost_open_is_sent_again_and_the_baud_switch_follows_the_sips():
    firmware = Firmware(RobotSettings(name="open"))
    with PtyRobot(firmware) as robot_end, NoiseRelay(robot_end.path, lose={OPEN: 1}) as line:
        with P3dx(line.path) as robot:  # 9600 and HOSTBAUD to 38400: the defaults
            robot.wait_sample(2.0)
            assert line.lost == [OPEN]
            assert robot.baud == firmware.line_baud == 38400
            drive(robot, 0.5)
            assert firmware.true_pose[0] > 0.0


def test_a_lost_hostbaud_falls_back_once_and_stays():
    firmware = Firmware(RobotSettings(name="hostbaud"))
    with PtyRobot(firmware) as robot_end, NoiseRelay(robot_end.path, lose={HOSTBAUD: 1}) as line:
        with P3dx(line.path) as robot:
            robot.wait_sample(2.0)
            sips = robot.health.sips
            drive(robot, 1.0)
            assert line.lost == [HOSTBAUD] and robot.baud == firmware.line_baud == 9600
            assert robot.health.sips >= sips + 5 and robot.health.state == "ok"  # SIPs flow at the old rate


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_through_one_percent_byte_noise_a_robot_connects_drives_and_stops(seed):
    firmware = Firmware(RobotSettings(name=f"noise{seed}"))
    with PtyRobot(firmware) as robot_end, NoiseRelay(robot_end.path, rate=1e-2, seed=seed) as line:
        with P3dx(line.path) as robot:
            robot.wait_sample(2.0)
            drive(robot, 1.0)
            assert firmware.motors_enabled and firmware.true_pose[0] > 0.05
            assert robot.baud == firmware.line_baud
        assert line.mangled > 0
        assert firmware.state is State.NOSYNC or not firmware.motors_enabled  # the stop reached it
