"""Ctrl-C and SIGTERM to a real `p3dx-hil run` process: every robot is stopped, the records are whole.

The robots are emulators in this test process behind real TCP sockets, so their command logs show
what the run sent after the signal. (The one-cycle bound itself is proven in lock-step in
test_runner.py; here real processes and sockets are the point, so the bound is the watchdog's.)
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from drivers.clock import WallClock
from drivers.sip import Command
from mock_robot.firmware import Firmware
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer
from wire import STOP, from_the_stop, motion_after_the_stop

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def two_tcp_robots():
    servers = [TcpRobotServer(Firmware(RobotSettings(name=f"tcp{i}"), WallClock())).start() for i in range(2)]
    yield servers
    for s in servers:
        s.stop()


def write_config(path: Path, servers) -> Path:
    config = yaml.safe_load((ROOT / "p3dx_hil" / "configs" / "two_robot_embedded.yaml").read_text())
    for robot, server in zip(config["robots"], servers, strict=True):
        robot["port"] = server.url
    path.write_text(yaml.safe_dump(config))
    return path


@pytest.mark.parametrize("sig,code,reason", [(signal.SIGINT, 130, "Ctrl-C"), (signal.SIGTERM, 143, "SIGTERM")])
def test_signal_stops_every_robot_and_keeps_the_run_folder(tmp_path, two_tcp_robots, sig, code, reason):
    config = write_config(tmp_path / "run.yaml", two_tcp_robots)
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "p3dx_hil.cli", "run", str(config), "--out", str(out), "--no-plot"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        ticks = out / "ticks.csv"
        deadline = time.monotonic() + 60
        while not (ticks.exists() and len(ticks.read_text().splitlines()) > 15):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the run did not start"
            time.sleep(0.05)
        sent_at = time.monotonic()
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1
    for server in two_tcp_robots:
        # judged against each robot's own stop, in the order it received the commands: a command the run
        # wrote just before the signal may still reach the robot after `sent_at` without being wrong
        fw = server.firmware
        sent = from_the_stop(fw)
        assert sent[:len(STOP)] == STOP and (Command.CLOSE, 1) in sent, sent
        assert not motion_after_the_stop(fw), f"motion after the stop: {sent}"
        close_at = fw.commands(Command.CLOSE)[-1][0]
        assert close_at - sent_at < 1.0  # long before the firmware's 2 s watchdog (one cycle: test_runner.py)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] and reason in summary["stop_reason"]
    rows = len((out / "ticks.csv").read_text().splitlines()) - 1
    assert rows == summary["steps_done"] >= 15


def _start_run(tmp_path, servers):
    config = write_config(tmp_path / "run.yaml", servers)
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "p3dx_hil.cli", "run", str(config), "--out", str(out), "--no-plot"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    return proc, out


def assert_interrupted_in_one_line(proc: subprocess.Popen, stderr: str) -> None:
    # -2: CPython may still exit by SIGINT after a handled KeyboardInterrupt; a shell shows 130 either way
    assert proc.returncode in (130, -signal.SIGINT), stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr


@pytest.mark.parametrize("delay", [0.25, 0.5, 0.8])
@pytest.mark.parametrize("times", [1, 2])
def test_early_ctrl_c_is_one_line_not_a_traceback(tmp_path, two_tcp_robots, delay, times):
    # during the imports and the connect (issue 11 #7): one line, exit 130, no robot left driving
    proc, _out = _start_run(tmp_path, two_tcp_robots)
    try:
        time.sleep(delay)
        for _ in range(times):
            proc.send_signal(signal.SIGINT)
            time.sleep(0.05)
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert_interrupted_in_one_line(proc, stderr)
    for server in two_tcp_robots:
        assert not [c for _, c in server.firmware.commands(Command.VEL) if c.arg], "a robot was driven"


def test_double_ctrl_c_records_the_interrupt_and_stops_every_robot(tmp_path, two_tcp_robots):
    proc, out = _start_run(tmp_path, two_tcp_robots)
    try:
        ticks = out / "ticks.csv"
        deadline = time.monotonic() + 60
        while not (ticks.exists() and len(ticks.read_text().splitlines()) > 10):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the run did not start"
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        time.sleep(0.02)  # the second lands while the first one's stop is being sent
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert_interrupted_in_one_line(proc, stderr)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] and summary["stop_reason"] == "interrupted (Ctrl-C)"
    for server in two_tcp_robots:
        names = [(c.command, c.arg) for _, c in server.firmware.commands()]
        assert (Command.ENABLE, 0) in names and names[-1] == (Command.CLOSE, 1)


def test_a_ctrl_c_that_an_extension_import_turns_into_an_import_error_is_still_an_interrupt(monkeypatch, capsys):
    # pybind11 modules (scipy's HiGHS) report a KeyboardInterrupt during their init as ImportError
    import os

    from p3dx_hil import cli
    from p3dx_hil.cli import link

    def importing(args):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)
        except KeyboardInterrupt:
            raise ImportError("initialization failed") from None

    monkeypatch.setattr(link, "ports", importing)
    assert cli.main(["ports"]) == 130
    assert capsys.readouterr().err == "p3dx-hil ports: interrupted\n"
    with pytest.raises(ImportError):  # without a Ctrl-C, an ImportError is a bug to show whole
        monkeypatch.setattr(link, "ports", lambda args: __import__("no_such_module_p3dx"))
        cli.main(["ports"])
