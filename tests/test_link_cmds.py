"""`p3dx-hil probe`, `drive`, `ports` end to end through the dispatcher, against TCP and pty robots."""

from __future__ import annotations

import subprocess
import sys
from types import SimpleNamespace

import pytest

import drivers.robot as robot_mod
from drivers.sip import Command
from mock_robot import Firmware, RobotSettings
from mock_robot.pty import PtyRobot
from mock_robot.tcp import TcpRobotServer
from p3dx_hil import cli, link_cmds
from tests.robot_fixture import FixtureRobot, PtyFixture, TcpFixture

CLOSING = [Command.VEL, Command.RVEL, Command.ENABLE, Command.CLOSE]


@pytest.fixture(params=["tcp", "pty"])
def served(request):
    """The fixture robot on a real TCP socket or a real pty."""
    server = (TcpFixture if request.param == "tcp" else PtyFixture)(FixtureRobot(name="CliBot"))
    with server:
        yield server


def last_commands(server, n=4):
    return [c.command for _, c in server.robot.commands[-n:]]


def test_probe_prints_identity_config_pose_battery_rate(served, capsys):
    assert cli.main(["probe", served.url]) == 0
    out = capsys.readouterr().out
    assert "CliBot (class Pioneer, subclass p3dx)" in out
    assert "serial FIX" in out and "watchdog 2000 ms" in out
    assert "pose      x +0.000 m  y +0.000 m" in out
    assert "battery   12.5 V, motors enabled" in out
    assert "sip rate " in out and " Hz over " in out
    assert last_commands(served) == CLOSING


def test_drive_moves_then_stops_and_closes(served, capsys):
    assert cli.main(["drive", served.url, "--v", "0.2", "--omega", "0.1", "--seconds", "1"]) == 0
    out = capsys.readouterr().out
    assert sum(line.startswith("t ") for line in out.splitlines()) >= 2 and "stopped " in out
    vels = [c.arg for c in served.robot.sent(Command.VEL)]
    assert 200 in vels and vels[-1] == 0
    assert 6 in [c.arg for c in served.robot.sent(Command.RVEL)]  # 0.1 rad/s = 5.7 deg/s -> 6
    assert last_commands(served) == CLOSING


def test_drive_clamps_and_says_so(capsys):
    with TcpFixture(FixtureRobot()) as server:
        assert cli.main(["drive", server.url, "--v", "3", "--omega", "-9", "--seconds", "0.3"]) == 0
        assert max(abs(c.arg) for c in server.robot.sent(Command.VEL)) == 400
        assert min(c.arg for c in server.robot.sent(Command.RVEL)) == -22
    assert "clamped   (v, omega) = (3.0, -9.0) to (0.4, -0.4)" in capsys.readouterr().out


def test_drive_stops_and_closes_on_ctrl_c(monkeypatch, capsys):
    real = robot_mod.P3dx.set_velocity
    calls = []

    def interrupted(self, v, omega):
        calls.append(v)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, v, omega)

    monkeypatch.setattr(robot_mod.P3dx, "set_velocity", interrupted)
    with TcpFixture(FixtureRobot()) as server:
        assert cli.main(["drive", server.url, "--v", "0.2", "--seconds", "30"]) == 130
        assert [c.command for _, c in server.robot.commands[-4:]] == CLOSING
    assert "interrupted" in capsys.readouterr().err


def test_drive_refuses_a_bad_duration(capsys):
    assert cli.main(["drive", "socket://127.0.0.1:1", "--v", "0.1", "--seconds", "0"]) == 2
    assert capsys.readouterr().err.strip() == "p3dx-hil drive: error: --seconds 0.0 must be a positive number"


def test_probe_of_a_missing_port_is_one_line(capsys):
    assert cli.main(["probe", "/dev/ttyUSB_p3dx_missing"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("p3dx-hil probe: error: no such port /dev/ttyUSB_p3dx_missing")


def test_probe_against_the_emulator_over_tcp_and_pty(capsys):
    for transport in (TcpRobotServer, PtyRobot):
        fw = Firmware(RobotSettings(name="EmuBot"))
        with transport(fw) as server:
            url = server.url if transport is TcpRobotServer else server.path
            assert cli.main(["probe", url]) == 0
        assert "EmuBot (class Pioneer, subclass p3dx)" in capsys.readouterr().out
        assert [c.command for _, c in fw.commands()][-2:] == [Command.ENABLE, Command.CLOSE]


def test_probe_as_a_subprocess():
    with TcpFixture(FixtureRobot(name="SubBot")) as server:
        done = subprocess.run(
            [sys.executable, "-m", "p3dx_hil.cli", "probe", server.url],
            capture_output=True, text=True, timeout=60,
        )
    assert done.returncode == 0, done.stderr
    assert "SubBot" in done.stdout


def test_ports_lists_by_id_first_with_a_permission_note(tmp_path, monkeypatch, capsys):
    by_id = tmp_path / "by-id"
    by_id.mkdir()
    usb = tmp_path / "ttyUSB0"
    usb.write_text("")
    (by_id / "usb-FTDI_FT232R_A1B2-if00-port0").symlink_to(usb)
    fake = [
        SimpleNamespace(device=str(tmp_path / "ttyS0"), description="n/a", hwid="n/a"),
        SimpleNamespace(device=str(usb), description="FT232R USB UART", hwid="USB VID:PID=0403:6001"),
    ]
    monkeypatch.setattr(link_cmds, "BY_ID_DIR", by_id)
    monkeypatch.setattr(link_cmds.list_ports, "comports", lambda: fake)
    monkeypatch.setattr(link_cmds.os, "access", lambda path, mode: path != str(usb))  # root: fake EACCES
    monkeypatch.setattr(link_cmds.os, "getgroups", lambda: [])
    assert cli.main(["ports"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{by_id / 'usb-FTDI_FT232R_A1B2-if00-port0'} -> {usb}  FT232R USB UART")
    assert lines[0].endswith("[no permission: sudo usermod -aG dialout $USER, then log out and in]")
    assert lines[1].startswith(str(tmp_path / "ttyS0")) and "no permission" not in lines[1]


def test_ports_with_none(monkeypatch, capsys):
    monkeypatch.setattr(link_cmds.list_ports, "comports", lambda: [])
    assert cli.main(["ports"]) == 0
    assert "no serial ports found" in capsys.readouterr().out



def test_probe_fails_on_a_robot_whose_sips_stop(capsys):
    # SIPs for 0.5 s, then none with the socket open: not a healthy "9.9 Hz" link (issue 11 #2)
    with TcpFixture(FixtureRobot(max_sips=5)) as server:
        assert cli.main(["probe", server.url]) == 2
    out, err = capsys.readouterr()
    assert "sip rate" not in out
    assert len(err.splitlines()) == 1 and "SIPs stopped" in err and server.url in err


def test_probe_rate_is_over_a_window_ending_now(capsys):
    with TcpFixture(FixtureRobot()) as server:
        assert cli.main(["probe", server.url]) == 0
    rate = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("sip rate"))
    assert " over 1.0 s" in rate or " over 1.1 s" in rate  # not the span between the first and last SIP


def test_drive_over_a_line_with_header_shaped_noise_keeps_every_sip(capsys):
    # every 3rd SIP is followed by FA FB F9 (a header counting 249 bytes): the run must not go stale
    with TcpFixture(FixtureRobot(burst_every=3)) as server:
        assert cli.main(["drive", server.url, "--v", "0.1", "--seconds", "1"]) == 0
        assert server.robot.sent(Command.VEL)[-1].arg == 0


def test_a_link_fault_while_driving_is_one_line_on_stderr():
    # the driver's log.error used to reach stderr through logging's last-resort handler (issue 11 #3)
    from mock_robot.faults import Faults

    with TcpRobotServer(Firmware(RobotSettings(name="Cut"), faults=Faults(disconnect_at=1.5))) as server:
        done = subprocess.run(
            [sys.executable, "-m", "p3dx_hil.cli", "drive", server.url, "--v", "0.1", "--seconds", "5"],
            capture_output=True, text=True, timeout=60,
        )
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.splitlines()) == 1 and done.stderr.startswith("p3dx-hil drive: error:"), done.stderr
