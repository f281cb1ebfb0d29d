"""Eight laptops (issue 30, item 6): eight `p3dx-hil agent` processes, one robot each, run the 8-robot wedge over
Zenoh on 127.0.0.1; eight `p3dx-hil learn --robot` processes learn it, every one holding the same weights after
every episode's updates; one agent or learner SIGKILLed mid-run, every other robot takes its stop within 600 ms,
as its own firmware logged it. Sixteen agents (the ring) behind the `slow` marker.

The robots are TCP emulators in this process (`fleet`): what a robot took is judged on its side of the wire.
"""

from __future__ import annotations

import json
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


# s of silence before an agent stops: the configs' 0.5 s, but 16 real-time agents on 2 shared cores can starve one
# that long (a spurious stop); a killed agent is found by its session's end, not by this
PEER_TIMEOUT = {8: 0.5, 16: 2.0}


def on_emulators(tmp_path: Path, n: int, steps: int):
    """`n` TCP emulators and `n` agent processes (not started) of the `n`-robot config, `--steps steps`."""
    servers = fleet.emulators(n)
    path = fleet.agents_yaml(RUN[n], tmp_path, [s.url for s in servers], start_timeout=90.0,
                             peer_timeout=PEER_TIMEOUT[n])
    return servers, fleet.Fleet(path, [f"r{i}" for i in range(n)], tmp_path, "agent", ["--steps", str(steps)])


@pytest.mark.slow  # the kill test below runs the eight as far, in the default suite (10-27 s each)
@pytest.mark.timeout(240)
@pytest.mark.parametrize("n", SIZES)
def test_agent_processes_one_robot_each_complete_a_short_run(tmp_path, n):
    steps = 30
    servers, agents = on_emulators(tmp_path, n, steps)
    try:
        said = agents.start().wait(timeout=200)
    finally:
        agents.stop(10.0)
        for s in servers:
            s.stop()
    failed = {name: (code, err.strip().splitlines()[-3:]) for name, (code, _, err) in said.items() if code != 0}
    assert not failed, failed  # each one's exit code and last lines: the first to fail says why the others waited
    names, done = set(agents.names), []
    for name in agents.names:
        summary = json.loads((agents.out(name) / "summary.json").read_text())
        # the first through its steps ends the run for all; under load an agent may have left the start ticks late,
        # or missed some (16 agents on 2 cores: 23 of 30)
        assert summary["stop_reason"] == "completed" and summary["steps_done"] >= steps // 2, (name, summary["steps_done"])
        done.append(summary["steps_done"])
        assert set(summary["links"]) == names  # the whole team, the others through their messages
        assert all(summary["links"][p]["sips_received"] >= 25 for p in names - {name})
    assert max(done) == steps
    for server in servers:  # each robot was driven, then took the stop and its port closed: on its own wire
        fw = server.firmware
        assert any(c.int_arg() for _, c in fw.commands(Command.VEL)), server.firmware.settings.name
        assert not motion_after_the_stop(fw) and fw.commands(Command.CLOSE)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("n", SIZES)
def test_one_agent_killed_every_other_robot_takes_its_stop_within_600_ms(tmp_path, n):
    """SIGKILL: no handler runs in the victim, its robot is left to the firmware's watchdog; each other robot's
    stop (VEL 0, RVEL 0, ENABLE 0) is timed from the kill by its own firmware's log (measured on 8 by
    benchmarks/bench_agents_kill.py: 13-97 ms at load 2-13, up to 469 ms at load 11-13 with the machine's other work
    busier; docs/agents.md)."""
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
    for name in agents.names:
        if name == victim:
            continue
        code, _, err = said[name]
        assert code == 1, (name, err[-2000:])
        reason = json.loads((agents.out(name) / "summary.json").read_text())["stop_reason"]
        assert f"stale link on {victim}: its agent is gone" in reason, reason  # its own finding, or another agent's
    late = fleet.stops_after_a_kill(agents.names, servers, victim, killed)
    if n == 8:  # the bound, for its eight laptops; 16 processes on 2 cores get 1/8 of a core each, and their
        # stops came 0.9-1.4 s after the kill (load 14-27, docs/agents.md): every robot stopped, no bound asserted
        assert max(late.values()) < KILL_TO_STOP, {k: round(v * 1000) for k, v in late.items()}


@pytest.mark.timeout(240)
def test_eight_learners_hold_the_same_weights_after_every_episode_and_one_killed_stops_the_others(tmp_path):
    """configs/learn/wedge_8_agents.yaml on TCP simulator robots (a session keeps each connected, SIM_SET_POSE
    between episodes), in real time: two short episodes, then one learner SIGKILLed in the third. Every process's
    records of the two (its team's weights after each episode's last update, its cost) are the same, bit for bit;
    every other robot takes its stop within 600 ms of the kill, by its firmware's log, and the episode the kill
    broke is kept by no one."""
    servers = fleet.emulators(8, simulator=True)
    path = fleet.agents_yaml(ROOT / "configs" / "learn" / "wedge_8_agents.yaml", tmp_path, [s.url for s in servers],
                             start_timeout=90.0)
    learners = fleet.Fleet(path, [f"r{i}" for i in range(8)], tmp_path, "learn", ["--episodes", "3", "--steps", "30"])
    victim = "r5"
    try:
        learners.start().wait_for_ticks(victim, 8, timeout=200, run="episodes/episode-0003")  # the others as far, +-1 s
        killed = learners.kill(victim)
        said = learners.wait(timeout=120)
    finally:
        learners.stop(10.0)
        for s in servers:
            s.stop()
    for name in learners.names:
        if name != victim:
            code, _, err = said[name]
            # its own finding, or another learner's told with its stop: either way the episode is kept by none
            assert code == 1 and "learning stopped: episode 3: " in err, (name, code, err[-1500:])
            assert f"stale link on {victim}: its agent is gone" in err, (name, err[-1500:])
    late = fleet.stops_after_a_kill(learners.names, servers, victim, killed)
    assert max(late.values()) < KILL_TO_STOP, {k: round(v * 1000) for k, v in late.items()}
    states = [json.loads((learners.out(n) / "state.json").read_text()) for n in learners.names]
    first = states[0]
    assert all(len(s["records"]) == 2 for s in states)  # episode 3, broken, kept by none: all resume from 2
    for state in states[1:]:
        for mine, theirs in zip(first["records"], state["records"], strict=True):
            np.testing.assert_array_equal(np.array(mine["weights"]), np.array(theirs["weights"]))
            assert mine["cost"] == theirs["cost"] and mine["learned"] == theirs["learned"]
        np.testing.assert_array_equal(np.array(first["weights"]), np.array(state["weights"]))
    assert sum(r["learned"] for r in first["records"]) > 0  # ticks the clamp did not cut: the team learned from them
    initial = np.array(first["records"][0]["weights"])
    assert not np.allclose(initial, initial[0, :3].tolist() * 2)  # they learned: not the initial weights
