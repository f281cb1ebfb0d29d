"""Serial rates over a real pty: the emulator's line talks one rate, a host at another hears noise;
`baud="auto"` finds the rate, HOSTBAUD moves both ends for one session, a stale session is closed;
bytes take their wire time (10 bits each) both ways."""

from __future__ import annotations

import time

import pytest
import serial

from drivers.clock import SimClock
from drivers.robot import P3dx
from drivers.sip import Command, PacketReader, PacketType, decode_sip, encode_command, encode_sip
from helpers import wait_until
from mock_robot import Firmware, RobotSettings
from mock_robot.cli import build_parser, robots_from
from mock_robot.firmware import State
from mock_robot.pty import PtyRobot
from p3dx_hil.cli import main
from wire import ARIA_OPEN, ARIA_SYNC, line_free_at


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
        with P3dx(server.path, baud="auto", hostbaud=False) as robot:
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
    from p3dx_hil.config.run import parse_run_config

    robot = {"name": "a", "port": "/dev/ttyUSB0", "baud": "auto", "start_pose": [0, 0, 0], "offset": [0, 0],
             "pinned": True}
    assert parse_run_config({"controller": "two_robot_1m", "robots": [robot]}, "m.yaml").robots[0].baud == "auto"


def sip_arrivals(robot: PtyRobot) -> list[float]:
    """Clock times at which each SIP's last byte reached the host, from the pty's delivery log."""
    reader, times = PacketReader(), []
    for t, chunk in robot.delivered:
        times += [t for p in reader.feed(chunk) if p.id in (PacketType.SIP_STOPPED, PacketType.SIP_MOVING)]
    return times


@pytest.mark.parametrize("baud", [9600, 38400])
def test_a_sip_takes_its_wire_time_on_the_line(baud):
    """16 sonar readings make an 89-byte SIP: 93 ms on the line at 9600 baud, 23 ms at 38400 (SimClock)."""
    clock = SimClock()
    firmware = Firmware(RobotSettings(sonar_range_mm=2000, serial_baud=baud), clock)
    with PtyRobot(firmware) as robot, serial.Serial(robot.path, baud, timeout=0) as port:
        for _, data in ARIA_SYNC + ARIA_OPEN:
            firmware.receive(data)  # the session, OPEN at t = 0: SIP slots at k * 0.1 s
        reader, heard_sips = PacketReader(), 0
        for step in range(1, 4001):  # 4 s in 1 ms steps: at 9600 the 185 ms of replies take 2.5 s to drain
            clock.advance(0.001)
            if step % 100 == 0:
                heard_sips += sum(p.id == PacketType.SIP_STOPPED for p in reader.feed(port.read(port.in_waiting)))
        arrivals = sip_arrivals(robot)
        wait_until(lambda: heard_sips + sum(p.id == PacketType.SIP_STOPPED
                                            for p in reader.feed(port.read(port.in_waiting))) >= len(arrivals))
    assert robot.bytes_lost == 0 and len(arrivals) >= 39
    sent = [0.1 * (n + 1) + late for n, late in enumerate(firmware.sip_lateness)]  # slot n + 1, at its tick
    wire = [t - s for t, s in zip(arrivals, sent, strict=True)]
    assert wire[-1] == pytest.approx(89 * 10 / baud, abs=0.0011)  # the line's wire time, to the 1 ms step
    if baud == 9600:  # the first SIP queued behind the handshake replies and the 138-byte CONFIG
        assert wire[0] == pytest.approx((6 + 6 + 28 + 138 + 89) * 10 / 9600 - sent[0], abs=0.0011)


def test_host_bytes_reach_the_firmware_after_their_wire_time():
    clock = SimClock()
    firmware = Firmware(RobotSettings(), clock)
    with PtyRobot(firmware) as robot, serial.Serial(robot.path, 9600, timeout=0) as port:
        port.write(encode_command(0))  # SYNC0: 6 bytes, 6.25 ms at 9600
        wait_until(lambda: line_free_at(robot)[1] > 0)  # the read loop has put them on the wire at t = 0
        assert line_free_at(robot)[1] == pytest.approx(6 * 10 / 9600)
        clock.advance(0.006)
        assert firmware.state is State.NOSYNC
        clock.advance(0.0005)
        assert firmware.state is State.SYNC0  # echoed, the echo itself now on the line back
        assert line_free_at(robot)[0] == pytest.approx(0.0065 + 6 * 10 / 9600)


@pytest.mark.parametrize("sonar", [False, True])
def test_the_driver_by_default_switches_to_38400_and_turns_the_sonar_off(sonar):
    firmware = Firmware(RobotSettings(name="line", sonar_range_mm=2000))  # FLASH 9600, 16 sonar readings
    with PtyRobot(firmware) as server:
        with P3dx(server.path, sonar=sonar) as robot:  # 9600 and hostbaud: the defaults
            assert robot.baud == 38400 and firmware.line_baud == 38400 and server.host_baud() == 38400
            first = robot.wait_sample()
            wait_until(lambda: robot.latest.seq > first.seq + 3)
            assert firmware.sonar_on is sonar and firmware.counters.commands[Command.SONAR] == (0 if sonar else 1)
            enabled = firmware.commands(Command.ENABLE)[-1][0]  # SONAR 0 came just before
            reader = PacketReader()
            sips = [decode_sip(p) for t, chunk in list(server.delivered) for p in reader.feed(chunk)
                    if p.id == PacketType.SIP_STOPPED and t > enabled + 0.05]  # 0.05: one 38400 SIP in flight
            assert sips and all(len(s.sonars) == (16 if sonar else 0) for s in sips)
            assert len(encode_sip(sips[-1])) == (89 if sonar else 41)
