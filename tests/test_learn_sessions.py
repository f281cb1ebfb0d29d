"""Learning sessions on persistent robots, as on the vendor's simulator or hardware: each robot keeps its one
connection from the first episode to the last (`p3dx-mock --simulator --one-client` robots over TCP stand in for
AMRISim), so an episode's end must leave them standing and enabled, never stopped for good.

One learner per robot (two `p3dx-hil learn --robot` processes over Zenoh): whichever agent is through its
episode first (forced here by giving one agent a tick more), both go on to the next episode and end with the
same weights and the same episode costs.
"""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers.clock import WallClock
from drivers.sip import Command
from mock_robot.faults import Faults
from mock_robot.firmware import Firmware
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer

pytest.importorskip("pettingzoo")
ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def simulator():
    """Two robots as AMRISim serves them: serial SIM (SIM_SET_POSE places them), one client per robot per run."""
    servers = [TcpRobotServer(Firmware(RobotSettings(name=f"sim{i}", serial="SIM"), WallClock(),
                                       Faults(one_client=True))).start() for i in range(2)]
    yield servers
    for s in servers:
        s.stop()


def agents_on(tmp_path: Path, servers) -> Path:
    data = yaml.safe_load((ROOT / "configs" / "learn" / "two_robot_agents.yaml").read_text())
    for robot, server in zip(data["robots"], servers, strict=True):
        robot["port"] = server.url
    data["agents"]["endpoints"] = {name: f"tcp/127.0.0.1:{free_port()}" for name in ("r0", "r1")}
    data["agents"]["key_prefix"] = f"p3dx/sessiontest{free_port()}"
    data["learning"]["stop_tolerance"] = 0.0  # every episode asked for
    path = tmp_path / "agents.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def episodes_csv(folder: Path) -> list[dict[str, str]]:
    with (folder / "episodes.csv").open() as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("first", ["r0", "r1"])
def test_two_learners_on_one_persistent_session_go_on_whichever_ends_an_episode_first(tmp_path, simulator, first):
    pytest.importorskip("zenoh")
    path, episodes = agents_on(tmp_path, simulator), 4
    outs = {name: tmp_path / name for name in ("r0", "r1")}
    steps = {name: "20" if name == first else "21" for name in outs}  # the one with a tick less is always through first
    procs = {name: subprocess.Popen(
        [sys.executable, "-m", "p3dx_hil.cli", "learn", str(path), "--robot", name, "--episodes", str(episodes),
         "--steps", steps[name], "--out", str(outs[name])],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for name in outs}
    said = {name: proc.communicate(timeout=240) for name, proc in procs.items()}
    for name, proc in procs.items():
        assert proc.returncode == 0, said[name]
    rows = {name: episodes_csv(outs[name]) for name in outs}
    assert [int(r["episode"]) for r in rows["r0"]] == list(range(1, episodes + 1)) == [int(r["episode"]) for r in rows["r1"]]
    np.testing.assert_array_equal(*(np.array(json.loads((outs[n] / "state.json").read_text())["weights"]) for n in outs))
    assert [r["cost"] for r in rows["r0"]] == [r["cost"] for r in rows["r1"]]  # the team's cost, the same on both
    for server in simulator:  # one connection for the whole session: the robot was never stopped for good before its end
        fw = server.firmware
        connected = fw.commands(Command.OPEN)[0][0] + 1.0  # the handshake's own CLOSE/OPEN are over by then
        opened = [t for t, _ in fw.commands(Command.OPEN) if t > connected]
        closes = [t for t, _ in fw.commands(Command.CLOSE) if t > connected]
        assert not opened and len(closes) == 1, (opened, closes)
        assert all(t >= closes[0] - 1.0 for t, c in fw.commands(Command.ENABLE) if not c.int_arg()), "disabled mid-session"
