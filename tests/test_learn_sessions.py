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
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import helpers
from drivers.clock import WallClock
from drivers.sip import Command
from helpers import free_port
from mock_robot.faults import Faults
from mock_robot.firmware import Firmware
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer

pytest.importorskip("pettingzoo")
ROOT = Path(__file__).resolve().parents[1]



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


@pytest.mark.parametrize("first", ["r0", pytest.param("r1", marks=pytest.mark.slow)])  # the mirror order: slow (15 s)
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


def test_two_learners_end_an_episode_on_the_safety_distance_together_and_go_on(tmp_path, simulator):
    """A safety stop of one laptop's agent reaches the other as the team's: both pause their robot (motors off,
    the link kept), record the episode as ended on the safety distance, and place and enable it for the next."""
    pytest.importorskip("zenoh")
    path, episodes = agents_on(tmp_path, simulator), 4
    data = yaml.safe_load(path.read_text())
    data["safety_distance"] = 1.0  # the formation's own spacing: closing in on it stops
    data["learning"].update(reset="auto", safety_stops=100)
    path.write_text(yaml.safe_dump(data))
    outs = {name: tmp_path / name for name in ("r0", "r1")}
    procs = {name: subprocess.Popen(
        [sys.executable, "-m", "p3dx_hil.cli", "learn", str(path), "--robot", name, "--episodes", str(episodes),
         "--steps", "40", "--out", str(outs[name])],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for name in outs}
    said = {name: proc.communicate(timeout=240) for name, proc in procs.items()}
    for name, proc in procs.items():
        assert proc.returncode == 0, said[name]
    rows = {name: episodes_csv(outs[name]) for name in outs}
    ended = {name: ["safety distance" in r["ended"] for r in rows[name]] for name in outs}
    assert len(rows["r0"]) == len(rows["r1"]) == episodes and ended["r0"] == ended["r1"] and any(ended["r0"]), rows
    np.testing.assert_array_equal(*(np.array(json.loads((outs[n] / "state.json").read_text())["weights"]) for n in outs))
    for server in simulator:
        one_connection(server)  # paused, never stopped for good: the session's one link to each robot
        disables = [t for t, c in server.firmware.commands(Command.ENABLE) if not c.int_arg()]
        assert len(disables) >= sum(ended["r0"]), disables  # every stop turned the motors off


def one_process_on(tmp_path: Path, servers, **learning) -> Path:
    """The two-robot learn config on `servers`, its safety distance so wide that the formation's own 1 m spacing
    is near it: some episodes end on the safety distance as the robots gather."""
    data = yaml.safe_load((ROOT / "configs" / "learn" / "two_robot.yaml").read_text())
    for robot, server in zip(data["robots"], servers, strict=True):
        robot["port"] = server.url
    data["safety_distance"] = 1.0  # the formation's own spacing: closing in on it stops
    data["learning"].update(stop_tolerance=0.0, reset="auto", **learning)
    path = tmp_path / "learn.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def learn_cli(path: Path, out: Path, episodes: int, steps: int) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "p3dx_hil.cli", "learn", str(path), "--episodes", str(episodes),
                           "--steps", str(steps), "--out", str(out)], cwd=out.parent, capture_output=True, text=True,
                          timeout=240)


def one_connection(server: TcpRobotServer) -> None:
    """The robot was connected once and closed once, at the session's end."""
    fw = server.firmware
    connected = fw.commands(Command.OPEN)[0][0] + 1.0  # the handshake's own CLOSE/OPEN are over by then
    assert not [t for t, _ in fw.commands(Command.OPEN) if t > connected]
    assert len([t for t, _ in fw.commands(Command.CLOSE) if t > connected]) == 1


@pytest.mark.slow  # 32 s; in the suite: two learners go on past a safety stop, and K in a row end a session
def test_episodes_that_end_on_the_safety_distance_end_the_episode_not_the_session(tmp_path, simulator):
    out = tmp_path / "learning"
    done = learn_cli(one_process_on(tmp_path, simulator, safety_stops=100), out, episodes=6, steps=40)
    assert done.returncode == 0, done.stderr
    rows = episodes_csv(out)
    ended = [r["ended"] for r in rows]
    assert len(rows) == 6 and any("safety distance" in e for e in ended), ended  # some stopped, all six ran
    for server in simulator:
        one_connection(server)
        fw = server.firmware  # every stop disabled the motors, and the next episode enabled them again
        disables = [t for t, c in fw.commands(Command.ENABLE) if not c.int_arg()]
        assert len(disables) >= sum("safety distance" in e for e in ended), disables
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 6 and summary["stopped"] is None and summary["ended"]["safety distance"] >= 1


def test_a_session_that_meets_its_safety_stops_in_a_row_ends_with_the_reason(tmp_path, simulator):
    out = tmp_path / "learning"
    done = learn_cli(one_process_on(tmp_path, simulator, safety_stops=1), out, episodes=6, steps=40)
    rows = episodes_csv(out)
    first = next(i for i, r in enumerate(rows) if "safety distance" in r["ended"])  # the first one ends it
    assert len(rows) == first + 1 and done.returncode == 1, done.stderr
    assert "1 in a row (learning.safety_stops): the robots are stopped for good" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_a_killed_session_resumed_on_restarted_robots_keeps_every_capture_byte_and_each_replays(tmp_path):
    def robots():
        return [TcpRobotServer(Firmware(RobotSettings(name=f"sim{i}", serial="SIM"), WallClock(),
                                        Faults(one_client=True))).start() for i in range(2)]

    out, first = tmp_path / "learning", robots()
    try:
        path = one_process_on(tmp_path, first, safety_stops=100)
        proc = subprocess.Popen([sys.executable, "-m", "p3dx_hil.cli", "learn", str(path), "--episodes", "3",
                                 "--steps", "30", "--out", str(out)], cwd=tmp_path, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        second = out / "episodes" / "episode-0002" / "ticks.csv"
        try:
            helpers.wait_until(lambda: second.exists() and len(second.read_text().splitlines()) > 5, 60, "episode 2")
        finally:
            proc.kill()  # SIGKILL: no handler, no stop, no record written on the way out
            proc.communicate()
    finally:
        for s in first:
            s.stop()
    captures = {p.name: p.read_bytes() for p in (out / "episodes").glob("*.wire.jsonl")}
    assert set(captures) == {"r0.wire.jsonl", "r1.wire.jsonl"} and all(captures.values())
    again = robots()  # the simulator restarted: a new session of the robots, the same learning folder
    try:
        path = one_process_on(tmp_path, again, safety_stops=100)
        done = subprocess.run([sys.executable, "-m", "p3dx_hil.cli", "learn", str(path), "--episodes", "3",
                               "--steps", "30", "--resume", str(out)], cwd=tmp_path, capture_output=True, text=True,
                              timeout=240)
    finally:
        for s in again:
            s.stop()
    assert done.returncode == 0, done.stderr
    assert [int(r["episode"]) for r in episodes_csv(out)] == [1, 2, 3]
    assert (out / "episodes" / "episode-0002.interrupted-1").is_dir()  # the killed episode, set aside
    for name, data in captures.items():  # the first segment whole, byte for byte; the second beside it
        assert (out / "episodes" / name).read_bytes() == data
        segment = out / "episodes" / name.replace(".wire.jsonl", ".2.wire.jsonl")
        assert segment.stat().st_size > 0
        for capture in (out / "episodes" / name, segment):
            replayed = subprocess.run([sys.executable, "-m", "p3dx_hil.cli", "replay", str(capture)],
                                      capture_output=True, text=True, timeout=60)
            assert replayed.returncode == 0 and "Traceback" not in replayed.stderr, replayed.stderr


def test_the_excitation_shrinks_as_the_mean_actor_settles_within_its_floor():
    from controllers.experience import excitation_scale

    a = np.array([1.0, 1.0, 1.0])
    assert excitation_scale([a], 0.05, 0.25) == 1.0  # nothing learned yet: explore in full
    assert excitation_scale([a, a * 1.10], 0.05, 0.25) == 1.0  # moving by 10 % an episode
    assert excitation_scale([a, a * 1.02], 0.05, 0.25) == pytest.approx(0.4)  # 2 % of the 5 % that explores in full
    assert excitation_scale([a, a], 0.05, 0.25) == 0.25  # settled: the floor


def test_an_episode_past_the_spacing_bound_ends_there_and_the_session_goes_on(tmp_path):
    from p3dx_hil.config.learn import load_learn_config
    from p3dx_hil.learning.session import learn

    data = yaml.safe_load((ROOT / "configs" / "learn" / "two_robot.yaml").read_text())
    data["learning"].update(stop_tolerance=0.0, spacing_bound={"error": 0.05, "after_step": 60},
                            excitation_schedule={"settle": 0.05, "floor": 0.25})
    path = tmp_path / "learn.yaml"
    path.write_text(yaml.safe_dump(data))
    config = load_learn_config(path)
    assert config.spacing_bound == (0.05, 60) and config.excitation_schedule == (0.05, 0.25)
    from drivers.clock import SimClock

    result = learn(config, tmp_path / "out", clock=SimClock(), episodes=3)
    assert result.stopped is None and len(result.records) == 3
    for r in result.records:  # the robots start 0.3-0.5 m off their places: no episode is 5 cm off by step 60
        assert "past the spacing bound 5 cm" in r.ended and r.steps == 61, r.ended
    assert result.records[0].excitation == 1.0 and all(0.25 <= r.excitation <= 1.0 for r in result.records)
    summary = result.summary
    assert summary["ended"] == {"spacing bound": 3} and summary["spacing_during_learning"]["episodes"] == 3


@pytest.mark.slow  # four learner processes in real time, about a minute
def test_four_learners_on_one_persistent_session_end_with_the_same_weights_and_costs(tmp_path):
    pytest.importorskip("zenoh")
    servers = [TcpRobotServer(Firmware(RobotSettings(name=f"sim{i}", serial="SIM"), WallClock(),
                                       Faults(one_client=True))).start() for i in range(4)]
    try:
        data = yaml.safe_load((ROOT / "configs" / "learn" / "four_robot_mobilesim.yaml").read_text())
        names = [r["name"] for r in data["robots"]]
        for robot, server in zip(data["robots"], servers, strict=True):
            robot["port"] = server.url
        data["agents"] = {"key_prefix": f"p3dx/four{free_port()}", "peer_timeout": 0.5, "start_timeout": 30.0,
                          "endpoints": {n: f"tcp/127.0.0.1:{free_port()}" for n in names}}
        data["learning"].update(stop_tolerance=0.0)
        path = tmp_path / "four.yaml"
        path.write_text(yaml.safe_dump(data))
        outs = {n: tmp_path / n for n in names}
        procs = {n: subprocess.Popen([sys.executable, "-m", "p3dx_hil.cli", "learn", str(path), "--robot", n,
                                      "--episodes", "3", "--steps", str(30 + i), "--out", str(outs[n])],
                                     cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for i, n in enumerate(names)}
        said = {n: p.communicate(timeout=300) for n, p in procs.items()}
    finally:
        for s in servers:
            s.stop()
    for n, p in procs.items():
        assert p.returncode == 0, said[n]
    weights = [np.array(json.loads((outs[n] / "state.json").read_text())["weights"]) for n in names]
    for w in weights[1:]:
        np.testing.assert_array_equal(weights[0], w)
    costs = [[r["cost"] for r in episodes_csv(outs[n])] for n in names]
    assert all(c == costs[0] for c in costs) and len(costs[0]) == 3
    for server in servers:
        one_connection(server)
