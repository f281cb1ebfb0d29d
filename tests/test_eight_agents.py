"""Eight laptops (issue 30, item 6): eight `p3dx-hil agent` processes, one robot each, run the 8-robot wedge over
Zenoh on 127.0.0.1; eight `p3dx-hil learn --robot` processes learn it, every one holding the same weights after
every episode's updates; one agent SIGKILLed mid-run, every other robot takes its stop within 600 ms, as its own
firmware logged it. Sixteen (the ring) behind the `slow` marker.

The robots are TCP emulators in this process (`fleet`), but for the learners, which run the shipped config as it
stands, each with its own embedded robot.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

import fleet
from drivers.sip import Command
from wire import motion_after_the_stop

pytest.importorskip("zenoh")
ROOT = Path(__file__).resolve().parents[1]
RUN = {8: ROOT / "configs" / "run" / "wedge_8_agents.yaml", 16: ROOT / "configs" / "run" / "ring_16_sim.yaml"}
KILL_TO_STOP = 0.6  # s, the issue's bound: from the kill to every other robot's stop, on the robots' side
SIZES = [8, pytest.param(16, marks=pytest.mark.slow)]  # 16 processes on 2 cores: a minute to start


def on_emulators(tmp_path: Path, n: int, steps: int):
    """`n` TCP emulators and `n` agent processes (not started) of the `n`-robot config, `--steps steps`."""
    servers = fleet.emulators(n)
    path = fleet.agents_yaml(RUN[n], tmp_path, [s.url for s in servers], start_timeout=90.0, peer_timeout=0.5)
    return servers, fleet.Fleet(path, [f"r{i}" for i in range(n)], tmp_path, "agent", ["--steps", str(steps)])


@pytest.mark.timeout(240)
@pytest.mark.parametrize("n", SIZES)
def test_agent_processes_one_robot_each_complete_a_short_run(tmp_path, n):
    servers, agents = on_emulators(tmp_path, n, steps=30)
    try:
        said = agents.start().wait(timeout=200)
    finally:
        agents.stop(10.0)
        for s in servers:
            s.stop()
    for name, (code, _, err) in said.items():
        assert code == 0, (name, err[-2000:])
    names = set(agents.names)
    for name in agents.names:
        summary = json.loads((agents.out(name) / "summary.json").read_text())
        assert summary["stop_reason"] == "completed" and summary["steps_done"] >= 29  # the first through ends all
        assert set(summary["links"]) == names  # the whole team, the others through their messages
        assert all(summary["links"][p]["sips_received"] >= 25 for p in names - {name})
    for server in servers:  # each robot was driven, then took the stop and its port closed: on its own wire
        fw = server.firmware
        assert any(c.int_arg() for _, c in fw.commands(Command.VEL)), server.firmware.settings.name
        assert not motion_after_the_stop(fw) and fw.commands(Command.CLOSE)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("n", SIZES)
def test_one_agent_killed_every_other_robot_takes_its_stop_within_600_ms(tmp_path, n):
    """SIGKILL: no handler runs in the victim, its robot is left to the firmware's watchdog; each other robot's
    stop (VEL 0, RVEL 0, ENABLE 0) is timed from the kill by its own firmware's log (measured: 13-88 ms on 8, by
    benchmarks/bench_agents_kill.py, docs/agents.md)."""
    servers, agents = on_emulators(tmp_path, n, steps=300)
    victim = f"r{n // 2 + 1}"  # a follower in the middle of the team
    try:
        agents.start()
        agents.wait_for_ticks(victim, 15, timeout=200)  # the team is driving
        killed = agents.kill(victim)
        said = agents.wait(timeout=60)
    finally:
        agents.stop(10.0)
        for s in servers:
            s.stop()
    assert said[victim][0] == -9
    late = {}
    for name, server in zip(agents.names, servers, strict=True):
        if name == victim:
            continue
        code, _, err = said[name]
        assert code == 1, (name, err[-2000:])
        reason = json.loads((agents.out(name) / "summary.json").read_text())["stop_reason"]
        assert f"stale link on {victim}: its agent is gone" in reason, reason  # its own finding, or another agent's
        at = fleet.stop_received_at(server.firmware, killed)
        assert at is not None, f"{name}'s robot took no stop"
        late[name] = at - killed
        assert not motion_after_the_stop(server.firmware), name
    assert max(late.values()) < KILL_TO_STOP, {k: round(v * 1000) for k, v in late.items()}


@pytest.mark.timeout(240)
def test_eight_learner_processes_hold_the_same_weights_after_every_update(tmp_path):
    """The shipped configs/learn/wedge_8_agents.yaml (embedded robots, real time), 2 short episodes: every
    process's record of every episode (its team's weights after the episode's last update, its cost) is the
    same, bit for bit."""
    path = fleet.agents_yaml(ROOT / "configs" / "learn" / "wedge_8_agents.yaml", tmp_path, start_timeout=90.0)
    names = [f"r{i}" for i in range(8)]
    learners = fleet.Fleet(path, names, tmp_path, "learn", ["--episodes", "2", "--steps", "20"])
    started = time.monotonic()
    try:
        said = learners.start().wait(timeout=220)
    finally:
        learners.stop(10.0)
    for name, (code, _, err) in said.items():
        assert code == 0, (name, err[-2000:], time.monotonic() - started)
    states = [json.loads((learners.out(n) / "state.json").read_text()) for n in names]
    assert all(len(s["records"]) == 2 for s in states)
    first = states[0]
    for state in states[1:]:
        for mine, theirs in zip(first["records"], state["records"], strict=True):
            np.testing.assert_array_equal(np.array(mine["weights"]), np.array(theirs["weights"]))
            assert mine["cost"] == theirs["cost"] and mine["learned"] == theirs["learned"]
        np.testing.assert_array_equal(np.array(first["weights"]), np.array(state["weights"]))
    assert sum(r["learned"] for r in first["records"]) > 0  # ticks the clamp did not cut: the team learned from them
    initial = np.array(first["records"][0]["weights"])
    assert not np.allclose(initial, initial[0, :3].tolist() * 2)  # they learned: not the initial weights
