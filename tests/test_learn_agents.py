"""One learner per laptop: two `p3dx-hil learn --robot` processes over Zenoh on 127.0.0.1, each with its own
embedded robot in real time, gossiping their weights every tick."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from drivers.sip import Command
from helpers import free_port

pytest.importorskip("pettingzoo")

ROOT = Path(__file__).resolve().parents[1]



def agents_config(tmp_path: Path, start_timeout: float = 20.0) -> Path:
    data = yaml.safe_load((ROOT / "configs" / "learn" / "two_robot_agents.yaml").read_text())
    data["agents"]["endpoints"] = {name: f"tcp/127.0.0.1:{free_port()}" for name in ("r0", "r1")}
    data["agents"]["key_prefix"] = f"p3dx/learntest{free_port()}"  # no crosstalk with any other run
    data["agents"]["start_timeout"] = start_timeout
    path = tmp_path / "learn_agents.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def learner(path: Path, name: str, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "p3dx_hil.cli", "learn", str(path), "--robot", name, *extra],
                            cwd=out.parent, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def weights(folder: Path) -> np.ndarray:
    return np.array(json.loads((folder / "state.json").read_text())["weights"])


def test_two_learners_over_zenoh_end_with_the_same_weights(tmp_path):
    pytest.importorskip("zenoh")
    path = agents_config(tmp_path)
    outs = {name: tmp_path / name for name in ("r0", "r1")}
    procs = {name: learner(path, name, outs[name], "--episodes", "2", "--steps", "40", "--out", str(outs[name]))
             for name in outs}
    results = {name: proc.communicate(timeout=120) for name, proc in procs.items()}
    for name, proc in procs.items():
        assert proc.returncode == 0, results[name]
        summary = json.loads((outs[name] / "summary.json").read_text())
        assert summary["episodes"] == 2 and summary["weight_disagreement"] < 1e-3
        for episode in ("episode-0001", "episode-0002"):
            ticks = (outs[name] / "episodes" / episode / "ticks.csv").read_text().splitlines()
            assert len(ticks) >= 40  # the header and the episode's ticks (the first to finish ends it for both)
        assert (outs[name] / "learned.npz").is_file() and (outs[name] / "learned.json").is_file()
    mine, theirs = weights(outs["r0"]), weights(outs["r1"])
    assert np.max(np.abs(mine - theirs)) < 1e-3  # each holds the team's rows: its own and the one it heard
    assert not np.allclose(mine, np.tile(mine[0, :3].tolist() * 2, (2, 1)))  # they learned: not the initial weights


@pytest.mark.slow  # about 80 s of real time: two sessions of two learners
def test_killing_one_learner_stops_the_others_robot_and_resume_goes_on(tmp_path):
    pytest.importorskip("zenoh")
    path = agents_config(tmp_path, start_timeout=3.0)
    outs = {name: tmp_path / name for name in ("r0", "r1")}
    procs = {name: learner(path, name, outs[name], "--episodes", "4", "--steps", "60", "--out", str(outs[name]))
             for name in outs}
    rows = outs["r0"] / "episodes.csv"
    deadline = time.monotonic() + 90
    while not (rows.exists() and len(rows.read_text().splitlines()) >= 2) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # into episode 2
    procs["r0"].send_signal(signal.SIGKILL)
    procs["r0"].wait(timeout=10)
    _, err = procs["r1"].communicate(timeout=60)
    assert procs["r1"].returncode == 1 and "learning stopped: episode 2: stale link on r0" in err
    summary = json.loads((outs["r1"] / "summary.json").read_text())
    assert summary["episodes"] == 1 and "stale link on r0" in summary["stopped"]
    assert (outs["r1"] / "learned.npz").is_file()  # its weights so far
    # the stop came as r0's Zenoh session closed with its killed process, before the peer timeout, by r1's own
    # clock: r0's last message was less old than that
    ticks = list(csv.DictReader((outs["r1"] / "episodes" / "episode-0002" / "ticks.csv").open()))  # before resume
    silence = float(ticks[-1]["r0.sip_age_s"])
    assert silence < 0.5, silence
    assert ticks[-1]["stop_reason"].startswith("stale link on r0: its agent is gone")
    # both kept episode 1 only (r1's episode 2 lost its peer), and both go on from there
    done = {name: len(json.loads((outs[name] / "state.json").read_text())["records"]) for name in outs}
    assert done == {"r0": 1, "r1": 1}
    path_resume = agents_config(tmp_path, start_timeout=20.0)
    procs = {name: learner(path_resume, name, outs[name], "--episodes", "2", "--steps", "40", "--resume", str(outs[name]))
             for name in outs}
    results = {name: proc.communicate(timeout=120) for name, proc in procs.items()}
    assert all(p.returncode == 0 for p in procs.values()), results
    for name in outs:
        rows = list(csv.DictReader((outs[name] / "episodes.csv").open()))
        assert [r["episode"] for r in rows] == ["1", "2"] and rows[1]["ended"] == "completed"
    assert (outs["r1"] / "episodes" / "episode-0002.interrupted-1" / "ticks.csv").is_file()
    assert np.max(np.abs(weights(outs["r0"]) - weights(outs["r1"]))) < 1e-3


@pytest.mark.slow  # tests/test_learn_sessions.py keeps one session on such robots in the default suite
def test_learning_on_simulator_robots_that_take_one_client(tmp_path):
    """configs/learn/two_robot_mobilesim.yaml against two AMRISim stand-ins over TCP that, as AMRISim, never take
    a second client: one session for every episode, the starts reached by SIM_SET_POSE, real time."""
    from drivers.clock import WallClock
    from mock_robot.faults import Faults
    from mock_robot.firmware import Firmware
    from mock_robot.settings import RobotSettings
    from mock_robot.tcp import TcpRobotServer
    from p3dx_hil.config.learn import load_learn_config
    from p3dx_hil.learning.session import learn

    clock = WallClock()
    firmwares = {n: Firmware(RobotSettings(name="AMRISim", serial="SIM"), clock, faults=Faults(one_client=True))
                 for n in ("r0", "r1")}
    data = yaml.safe_load((ROOT / "configs" / "learn" / "two_robot_mobilesim.yaml").read_text())
    with TcpRobotServer(firmwares["r0"]) as s0, TcpRobotServer(firmwares["r1"]) as s1:
        data["robots"][0]["port"], data["robots"][1]["port"] = s0.url, s1.url
        path = tmp_path / "learn_sim.yaml"
        path.write_text(yaml.safe_dump(data))
        config = load_learn_config(path)
        config = replace(config, training=replace(config.training, steps=30))
        result = learn(config, tmp_path / "out", episodes=2, clock=clock)  # real time, as the CLI runs it
        assert result.stopped is None and [r.ended for r in result.records] == ["completed", "completed"]
    for fw in firmwares.values():
        assert len(fw.commands(Command.SIM_SET_POSE)) == 2  # on connect, then before episode 2
        assert fw.commands(Command.CLOSE, since=1.0)  # the session's end
    assert (tmp_path / "out" / "episodes" / "r0.wire.jsonl").is_file()  # one capture of the session's link
