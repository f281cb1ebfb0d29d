"""`p3dx-hil probe`, `drive`, `ports` end to end through the dispatcher, against the emulator on TCP and a pty."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from types import SimpleNamespace

import pytest

import drivers.robot as robot_mod
from drivers.sip import Command
from mock_robot import Firmware, RobotSettings
from mock_robot.faults import Faults
from mock_robot.pty import PtyRobot
from mock_robot.tcp import TcpRobotServer
from p3dx_hil import cli
from p3dx_hil.cli import link

CLOSING = [Command.VEL, Command.RVEL, Command.ENABLE, Command.CLOSE]


@contextmanager
def serving(transport: str = "tcp", settings: RobotSettings | None = None,
            faults: Faults | None = None) -> Iterator[SimpleNamespace]:
    """An emulated robot on a real TCP socket (127.0.0.1, port 0) or a real pty: `.url`, `.firmware`."""
    firmware = Firmware(settings or RobotSettings(name="CliBot"), faults=faults or Faults())
    if transport == "tcp":
        with TcpRobotServer(firmware) as server:
            yield SimpleNamespace(url=server.url, firmware=firmware)
    else:
        with PtyRobot(firmware) as pty:
            yield SimpleNamespace(url=pty.path, firmware=firmware)


@pytest.fixture(params=["tcp", "pty"])
def served(request):
    with serving(request.param) as server:
        yield server


def sent(server: SimpleNamespace, number: int) -> list:
    return [c for _, c in server.firmware.commands(number)]


def last_commands(server: SimpleNamespace, n: int = 4) -> list[int]:
    return [c.command for _, c in server.firmware.commands()[-n:]]


def test_probe_prints_identity_config_pose_battery_rate(served, capsys):
    assert cli.main(["probe", served.url]) == 0
    out = capsys.readouterr().out
    assert "CliBot (class Pioneer, subclass p3dx)" in out
    assert f"serial {served.firmware.settings.serial}," in out and "watchdog 2000 ms" in out
    assert "pose      x +0.000 m  y +0.000 m" in out
    assert "battery   12.5 V, motors enabled" in out
    assert "sip rate " in out and " Hz over " in out
    assert last_commands(served) == CLOSING


def test_drive_moves_then_stops_and_closes(served, capsys):
    assert cli.main(["drive", served.url, "--v", "0.2", "--omega", "0.1", "--seconds", "1"]) == 0
    out = capsys.readouterr().out
    assert sum(line.startswith("t ") for line in out.splitlines()) >= 2 and "stopped " in out
    vels = [c.arg for c in sent(served, Command.VEL)]
    assert 200 in vels and vels[-1] == 0
    assert 6 in [c.arg for c in sent(served, Command.RVEL)]  # 0.1 rad/s = 5.7 deg/s -> 6
    assert last_commands(served) == CLOSING


def test_drive_clamps_and_says_so(capsys):
    with serving() as server:
        assert cli.main(["drive", server.url, "--v", "3", "--omega", "-9", "--seconds", "0.3"]) == 0
        assert max(abs(c.arg) for c in sent(server, Command.VEL)) == 400
        assert min(c.arg for c in sent(server, Command.RVEL)) == -22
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
    with serving() as server:
        assert cli.main(["drive", server.url, "--v", "0.2", "--seconds", "30"]) == 130
        assert last_commands(server) == CLOSING
    assert "interrupted" in capsys.readouterr().err


def test_drive_refuses_a_bad_duration(capsys):
    assert cli.main(["drive", "socket://127.0.0.1:1", "--v", "0.1", "--seconds", "0"]) == 2
    assert capsys.readouterr().err.strip() == "p3dx-hil drive: error: --seconds 0.0 must be a positive number"


def test_probe_of_a_missing_port_is_one_line(capsys):
    assert cli.main(["probe", "/dev/ttyUSB_p3dx_missing"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("p3dx-hil probe: error: no such port /dev/ttyUSB_p3dx_missing")


def test_probe_as_a_subprocess():
    with serving(settings=RobotSettings(name="SubBot")) as server:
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
    monkeypatch.setattr(link, "BY_ID_DIR", by_id)
    monkeypatch.setattr(link.list_ports, "comports", lambda: fake)
    monkeypatch.setattr(link.os, "access", lambda path, mode: path != str(usb))  # root: fake EACCES
    monkeypatch.setattr(link.os, "getgroups", lambda: [])
    assert cli.main(["ports"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{by_id / 'usb-FTDI_FT232R_A1B2-if00-port0'} -> {usb}  FT232R USB UART")
    assert lines[0].endswith("[no permission: sudo usermod -aG dialout $USER, then log out and in]")
    assert lines[1].startswith(str(tmp_path / "ttyS0")) and "no permission" not in lines[1]


def test_ports_with_none(monkeypatch, capsys):
    monkeypatch.setattr(link.list_ports, "comports", lambda: [])
    assert cli.main(["ports"]) == 0
    assert "no serial ports found" in capsys.readouterr().out


def test_probe_fails_on_a_robot_whose_sips_stop(capsys):
    # SIPs for 0.5 s, then none with the socket open: not a healthy "9.9 Hz" link (issue 11 #2)
    with serving(faults=Faults(sips_stop_after=5)) as server:
        assert cli.main(["probe", server.url]) == 2
    out, err = capsys.readouterr()
    assert "sip rate" not in out
    assert len(err.splitlines()) == 1 and "SIPs stopped" in err and server.url in err


def test_probe_rate_is_over_a_window_ending_now(capsys):
    with serving() as server:
        assert cli.main(["probe", server.url]) == 0
    rate = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("sip rate"))
    assert " over 1.0 s" in rate or " over 1.1 s" in rate  # not the span between the first and last SIP


def test_drive_over_a_line_with_header_shaped_noise_keeps_every_sip(capsys):
    # every 3rd SIP is followed by FA FB F9 (a header counting 249 bytes): the run must not go stale
    with serving(faults=Faults(header_noise_every=3)) as server:
        assert cli.main(["drive", server.url, "--v", "0.1", "--seconds", "1"]) == 0
        assert sent(server, Command.VEL)[-1].arg == 0


def test_a_link_fault_while_driving_is_one_line_on_stderr():
    # the driver's log.error used to reach stderr through logging's last-resort handler (issue 11 #3)
    with TcpRobotServer(Firmware(RobotSettings(name="Cut"), faults=Faults(disconnect_at=1.5))) as server:
        done = subprocess.run(
            [sys.executable, "-m", "p3dx_hil.cli", "drive", server.url, "--v", "0.1", "--seconds", "5"],
            capture_output=True, text=True, timeout=60,
        )
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.splitlines()) == 1 and done.stderr.startswith("p3dx-hil drive: error:"), done.stderr
