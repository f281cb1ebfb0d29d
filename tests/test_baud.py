"""Serial rates over a real pty: the emulator's line talks one rate, a host at another hears noise;
`baud="auto"` finds the rate, HOSTBAUD moves both ends for one session, a stale session is closed."""

from __future__ import annotations

import time

import pytest
import serial

from drivers.robot import P3dx
from drivers.sip import Command, PacketReader, encode_command
from mock_robot import Firmware, RobotSettings
from mock_robot.cli import robots_from, build_parser
from mock_robot.firmware import State
from mock_robot.pty import PtyRobot
from p3dx_hil.cli import main


def wait_until(condition, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


def heard(port: serial.Serial, seconds: float) -> tuple[int, int]:
    """(packets, noise bytes) the host decodes in `seconds`."""
    reader, deadline = PacketReader(), time.monotonic() + seconds
    packets = 0
    while time.monotonic() < deadline:
        packets += len(reader.feed(port.read(max(1, port.in_waiting))))
    return packets, reader.stats.garbage_bytes


def test_a_host_at_the_wrong_rate_hears_only_noise_and_auto_finds_the_rate():
    firmware = Firmware(RobotSettings(name="fast", serial_baud=38400))
    with PtyRobot(firmware) as server:
        with serial.Serial(server.path, 9600, timeout=0.05) as port:
            port.write(encode_command(0) * 3)  # SYNC0 at 9600 reaches a 38400 robot as noise
            assert heard(port, 0.5)[0] == 0 and firmware.state is State.NOSYNC
            port.flush()
            port.baudrate = 38400
            port.write(encode_command(0))
            packets, _ = heard(port, 0.5)
            assert packets == 1 and firmware.state is State.SYNC0
            port.write(encode_command(Command.CLOSE, 1))
            wait_until(lambda: firmware.state is State.NOSYNC)
        with P3dx(server.path, baud="auto") as robot:
            assert robot.baud == 38400 and robot.identity.name == "fast"
            first = robot.wait_sample()
            robot.set_velocity(0.2, 0.0)
            wait_until(lambda: robot.latest.odometry.v > 0.1 and robot.latest.seq > first.seq + 3)
        wait_until(lambda: firmware.state is State.NOSYNC)


def test_hostbaud_moves_both_ends_for_one_session_only():
    firmware = Firmware(RobotSettings(name="switch"))
    with PtyRobot(firmware) as server:
        with P3dx(server.path, baud="auto", hostbaud=True) as robot:
            assert robot.baud == 38400 and firmware.line_baud == 38400 and server.host_baud() == 38400
            first = robot.wait_sample()
            wait_until(lambda: robot.latest.seq > first.seq + 5)  # SIPs keep decoding at the new rate
        wait_until(lambda: firmware.state is State.NOSYNC)
        assert firmware.line_baud == 9600 and firmware.host_baud == 38400  # back to the FLASH rate


def test_auto_closes_a_stale_session_left_at_another_rate_then_syncs_at_the_flash_rate():
    firmware = Firmware(RobotSettings(name="stale"))
    with PtyRobot(firmware) as server:
        crashed = P3dx(server.path, hostbaud=True, threaded=False)
        crashed.connect()
        assert crashed.baud == 38400
        crashed._close_port()  # the host dies: no CLOSE, the robot streams on at 38400
        with P3dx(server.path, baud="auto") as robot:
            assert robot.baud == 9600 and robot.identity.name == "stale"
            robot.wait_sample()


def test_probe_defaults_to_auto_and_the_mock_cli_sets_the_rate(capsys):
    args = build_parser().parse_args(["--pty", "--baud", "115200"])
    (firmware,) = robots_from(args)
    assert firmware.line_baud == 115200
    with PtyRobot(firmware) as server:
        assert main(["probe", server.path]) == 0
    out = capsys.readouterr().out
    assert "115200 baud" in out


@pytest.mark.parametrize("baud", ["1234", "fast"])
def test_a_bad_cli_rate_is_refused(baud, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["probe", "/dev/null", "--baud", baud])
    assert exit_.value.code == 2 and "is not auto or one of 9600" in capsys.readouterr().err


def test_a_run_config_may_leave_the_rate_to_auto():
    from p3dx_hil.runconfig import parse_run_config

    robot = {"name": "a", "port": "/dev/ttyUSB0", "baud": "auto", "start_pose": [0, 0, 0], "offset": [0, 0],
             "pinned": True}
    assert parse_run_config({"controller": "two_robot_1m", "robots": [robot]}, "m.yaml").robots[0].baud == "auto"
