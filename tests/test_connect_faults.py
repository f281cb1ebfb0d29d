"""A robot port that refuses (issue 11 #8): one line naming file and key, and every robot already
connected is stopped before any port is let go."""

from __future__ import annotations

import socket
from pathlib import Path

import yaml

from drivers.clock import WallClock
from drivers.robot import STOP_SILENT_S
from drivers.sip import Command
from mock_robot.firmware import Firmware
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer
from p3dx_hil import cli

ROOT = Path(__file__).resolve().parents[1]


def closed_port() -> str:
    """A TCP port on 127.0.0.1 that nothing listens on (bound to 0, read back, closed)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"socket://127.0.0.1:{s.getsockname()[1]}"


def test_a_refused_port_names_file_and_key_and_stops_all_before_closing(tmp_path, capsys):
    servers = [TcpRobotServer(Firmware(RobotSettings(name=f"up{i}"), WallClock())).start() for i in range(2)]
    try:
        config = yaml.safe_load((ROOT / "configs" / "run" / "four_robot_sim.yaml").read_text())
        ports = [servers[0].url, servers[1].url, closed_port(), closed_port()]
        for robot, port in zip(config["robots"], ports, strict=True):
            robot["port"] = port
        path = tmp_path / "four.yaml"
        path.write_text(yaml.safe_dump(config))
        assert cli.main(["run", str(path), "--out", str(tmp_path / "run"), "--no-plot"]) == 2
    finally:
        for server in servers:
            server.stop()
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"p3dx-hil run: error: {path}: robots[2].port: connection refused at {ports[2]}")
    stops = []
    for server in servers:
        log = [(t, c.command, c.arg) for t, c in server.firmware.commands()]
        assert [(cmd, arg) for _, cmd, arg in log][-4:] == [
            (Command.VEL, 0), (Command.RVEL, 0), (Command.ENABLE, 0), (Command.CLOSE, 1)]
        stops.append(next(t for t, cmd, arg in log if (cmd, arg) == (Command.ENABLE, 0)))
    # all stops went out together, not one robot's close (its wait for the robot to show it stopped) after another's
    assert max(stops) - min(stops) < STOP_SILENT_S  # the shortest a close waits for the robot to show it stopped
