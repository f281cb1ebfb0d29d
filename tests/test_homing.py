"""`reset: drive`: a session's robots driven back to the next episode's starts, one at a time, through the run
loop, on embedded robots told `simulator: false` (the real-robot path: no SIM_SET_POSE), lock-step."""

from __future__ import annotations

import contextlib
import csv
import functools
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("pettingzoo")

import p3dx_hil.learning.placement as placement
import p3dx_hil.learning.session as learn_module
from controllers.homing import GAINS, Blocked, approach, homing_order
from controllers.scenarios import ring_scenario
from drivers.health import LinkState
from drivers.sip import Command
from mock_robot.faults import Faults
from p3dx_hil.agents.protocol import Part
from p3dx_hil.cli import main
from p3dx_hil.compose.runner import open_robots
from p3dx_hil.config.file import ConfigError
from p3dx_hil.config.learn import load_learn_config
from p3dx_hil.learning.env import FormationEnv
from p3dx_hil.learning.placement import HomingFailed
from p3dx_hil.learning.session import learn

TWO = Path(__file__).resolve().parent.parent / "configs" / "learn" / "two_robot.yaml"
V_CAP_MM_S, W_CAP_DEG_S = 400, math.floor(math.degrees(0.4))  # the clamp on the wire: VEL mm/s, RVEL whole deg/s


def real_robots_yaml(tmp_path: Path, reset: str = "drive", safety: dict | None = None, **learning) -> Path:
    """The shipped two-robot learn config, its embedded robots told `simulator: false` (driven as real ones)."""
    data = yaml.safe_load(TWO.read_text())
    for robot in data["robots"]:
        robot["simulator"] = False
    data["learning"].update(reset=reset, **learning)
    if safety is not None:
        data["safety"] = safety
    path = tmp_path / "learn.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class Watched(FormationEnv):
    """Where each robot truly stood when each episode started, and the episode's starts."""

    seen: list[list[tuple[tuple[float, float, float], tuple[float, float, float]]]]
    fleets: list

    def reset(self, seed=None, options=None):
        out = super().reset(seed=seed, options=options)
        assert self.experiment is not None and self.fleet is not None
        Watched.fleets.append(self.fleet)
        Watched.seen.append([(self.fleet.robots[rc.name].true_world_pose(), rc.start_pose)
                             for rc in self.experiment.config.robots])
        return out


def faulty_robots(monkeypatch, **faults: Faults) -> list:
    """The session's robots opened with emulator faults (by robot name); the list gets the `Robots`."""
    opened: list = []

    @functools.wraps(open_robots)
    def opening(*args, **kwargs):
        kwargs["faults"] = faults
        with open_robots(*args, **kwargs) as robots:
            opened.append(robots)
            yield robots

    monkeypatch.setattr(placement, "open_robots", contextlib.contextmanager(opening))
    return opened


def assert_stopped_for_good(firmware, name: str) -> None:
    """VEL 0, RVEL 0, ENABLE 0 and CLOSE, in that order, and nothing that moves after them."""
    kinds = [(c.command, c.int_arg()) for _, c in firmware.commands()]
    assert (Command.ENABLE, 0) in kinds and (Command.CLOSE, 1) in kinds, name
    first_stop = kinds.index((Command.ENABLE, 0))
    assert kinds[first_stop - 2:first_stop] == [(Command.VEL, 0), (Command.RVEL, 0)], name
    assert not [k for k in kinds[first_stop:] if k[0] in (Command.VEL, Command.RVEL) and k[1]], name


def ticks(folder: Path) -> list[dict[str, str]]:
    with (folder / "ticks.csv").open() as f:
        return list(csv.DictReader(f))


def test_a_learn_session_drives_each_robot_to_each_start_under_the_clamp_and_apart(tmp_path, monkeypatch):
    Watched.seen, Watched.fleets = [], []
    monkeypatch.setattr(learn_module, "FormationEnv", Watched)
    config = load_learn_config(real_robots_yaml(tmp_path, steps=60))
    result = learn(config, tmp_path / "l", episodes=3)
    assert result.stopped is None and [r.ended for r in result.records] == ["completed"] * 3
    assert len(Watched.seen) == 3
    for episode, robots in enumerate(Watched.seen, 1):
        for (x, y, theta), start in robots:  # the emulator's truth: the drive's residual and the odometry's drift
            assert math.dist((x, y), start[:2]) <= GAINS.position_tolerance, (episode, start)
            assert abs(math.remainder(theta - start[2], math.tau)) <= GAINS.heading_tolerance, (episode, start)
    fleet = Watched.fleets[0]
    assert all(f is fleet for f in Watched.fleets)  # one session: the robots stayed connected
    safety = config.run.safety_distance
    for episode in (1, 2, 3):
        folder = tmp_path / "l" / "episodes" / f"episode-{episode:04d}" / "homing"
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["stop_reason"] == "homed" and summary["min_separation_m"] >= safety
        rows = ticks(folder)
        for name in ("r0", "r1"):
            assert max(abs(float(r[f"{name}.v_cmd"])) for r in rows) <= GAINS.speed + 1e-3
            assert max(abs(float(r[f"{name}.omega_cmd"])) for r in rows) <= GAINS.turn_rate + 1e-3
        moving = [{n for n in ("r0", "r1") if float(r[f"{n}.v_cmd"]) or float(r[f"{n}.omega_cmd"])} for r in rows]
        assert all(len(m) <= 1 for m in moving)  # one robot at a time
        assert {n for m in moving for n in m} == {"r0", "r1"}  # and each was driven (the spread moved every start)
    for name, robot in fleet.robots.items():
        firmware = robot.firmware
        assert not firmware.commands(Command.SIM_SET_POSE), name  # the real-robot path: driven, not placed
        assert all(t < 1.0 for t, _ in firmware.commands(Command.OPEN)), name  # one session, opened at the start
        vel = [abs(c.int_arg()) for _, c in firmware.commands(Command.VEL)]
        rvel = [abs(c.int_arg()) for _, c in firmware.commands(Command.RVEL)]
        assert vel and max(vel) <= V_CAP_MM_S and max(rvel) <= W_CAP_DEG_S, name
        assert_stopped_for_good(firmware, name)  # the session's end


def test_auto_reset_on_robots_told_simulator_false_is_refused_at_load(tmp_path):
    with pytest.raises(ConfigError, match=r"learning\.reset: found 'auto', allowed manual or drive: r0, r1 told"):
        load_learn_config(real_robots_yaml(tmp_path, reset="auto"))


def test_the_order_drives_first_the_robot_standing_in_the_other_s_way():
    # r0's line to its goal runs through where r1 stands; r1's own line is clear of r0
    poses, goals = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)], [(2.0, 0.0, 0.0), (1.0, 2.0, 0.0)]
    assert homing_order(poses, goals, 0.7) == [1, 0]
    apart = [(-1.0, 0.0, 0.0), (2.0, 0.0, 0.0)]  # standing closer than the clearance, each driving away from the other
    assert homing_order(poses, apart, 1.5) == [0, 1]
    crossing = [(2.0, 0.0, 0.0), (-1.0, 0.0, 0.0)]  # each goal behind the other robot
    blocked = homing_order(poses, crossing, 0.7)
    assert isinstance(blocked, Blocked) and blocked.gap == pytest.approx(0.0)


def first_permutation(poses, goals, clear: float) -> list[int] | None:
    """The exhaustive search `homing_order` replaced (every order, the config's first; None if none works), its
    `approach` calls memoised: each is one robot's path against one other robot standing or at its goal."""
    n = len(poses)
    gap = {(i, j, at_goal): approach(poses[i], goals[i], (goals if at_goal else poses)[j])
           for i in range(n) for j in range(n) if i != j for at_goal in (False, True)}
    for order in itertools.permutations(range(n)):
        driven: set[int] = set()
        for i in order:
            if any(gap[i, j, j in driven] < clear for j in range(n) if j != i):
                break
            driven.add(i)
        else:
            return list(order)
    return None


def must_go_before(poses, goals, clear: float, u: int, w: int) -> bool:
    """u must be driven before w: w's path passes where u stands, or u's path passes w's goal."""
    return approach(poses[w], goals[w], poses[u]) < clear or approach(poses[u], goals[u], goals[w]) < clear


def test_the_order_is_the_exhaustive_search_s_first_and_blocked_is_a_true_cycle():
    rng = np.random.default_rng(0)
    blocked = ordered = 0
    for _ in range(300):
        n = int(rng.integers(2, 7))
        poses, goals = rng.uniform(0, 4, (n, 2)).tolist(), rng.uniform(0, 4, (n, 2)).tolist()
        found, expected = homing_order(poses, goals, 0.7), first_permutation(poses, goals, 0.7)
        if expected is not None:
            assert found == expected
            ordered += 1
            continue
        assert isinstance(found, Blocked) and len(found.cycle) >= 2 and len(set(found.cycle)) == len(found.cycle)
        cycle = found.cycle
        assert all(must_go_before(poses, goals, 0.7, u, w) for u, w in zip(cycle, cycle[1:] + cycle[:1], strict=True))
        assert found.robot in cycle and found.by in cycle and found.gap < 0.7
        assert found.gap == approach(poses[found.robot], goals[found.robot], found.at)
        assert list(found.at) in (poses[found.by], goals[found.by])
        blocked += 1
    assert blocked > 30 and ordered > 30  # both kinds met


def test_sixteen_robots_on_a_ring_each_taking_its_neighbour_s_place():
    """Robot i drives to where robot i + 1 stands, so i + 1 goes first: the one order is from the last robot
    back (the exhaustive search's last of 16! = 2e13); with no robot leaving the ring, a cycle of all 16."""
    ring = ring_scenario(16).starts
    poses = [(x, y, 0.0) for x, y in ring]
    goals = [poses[i + 1] for i in range(15)]
    x, y = ring[15]
    out = 1.0 + 1.5 / math.hypot(x, y)
    leaving = [*goals, (out * x, out * y, 0.0)]  # robot 15 out of the ring, 1.5 m radially
    assert homing_order(poses, leaving, 0.74) == list(range(15, -1, -1))
    around = homing_order(poses, [*goals, poses[0]], 0.74)  # robot 15 to robot 0's place
    assert isinstance(around, Blocked) and around.cycle == (0, *range(15, 0, -1))
    assert around.gap == pytest.approx(0.0) and around.at == tuple(poses[around.by][:2])


def test_starts_no_straight_path_reaches_fail_at_once_in_one_line_with_the_robots_stopped(tmp_path):
    config = load_learn_config(real_robots_yaml(tmp_path)).run
    env = FormationEnv(config, steps=20, run_dir=tmp_path / "env", placement="drive")
    # r0 from (0, 0) to behind r1 (at (-1, -1.5)), r1 to beyond r0: every order runs one through the other
    with pytest.raises(HomingFailed) as failure:
        env.reset(seed=0, options={"starts": [[-2.0, -3.0, 0.0], [1.0, 1.5, 0.0]]})
    line = str(failure.value)
    assert "\n" not in line and "no order drives each robot to its start" in line and "reset: manual" in line
    assert "(r0 -> r1 -> r0: each must go before the next; r0's path comes 0.00 m from r1 at (-1.00, -1.50) m)" in line
    assert "r0 at (0.00, 0.00 m, 0 deg)" in line and "r1 at (-1.00, -1.50 m, 0 deg)" in line
    assert env.session.robots is not None
    for driver in env.session.robots.drivers:
        assert driver.health.state is LinkState.CLOSED
        firmware = env.session.robots.fleet.robots[driver.name].firmware
        assert not [c for _, c in firmware.commands(Command.VEL) if c.int_arg()]  # nothing moved
        assert_stopped_for_good(firmware, driver.name)
    assert json.loads((tmp_path / "env" / "episode-0001" / "homing" / "summary.json").read_text())["finished"]
    env.close()


@pytest.mark.parametrize("stop_on_stall, why", [
    (True, "homing r0 to its start (0.30, 0.20 m, 17 deg): stall on r1"),  # r1's SIPs stop the drive of the first
    (False, "homing: r1 did not reach its start (-1.30, -1.40 m, -17 deg) within its budget of"),  # r0 got there
], ids=["the supervisor", "the time budget"])
def test_a_robot_that_cannot_reach_its_start_stops_every_robot(tmp_path, monkeypatch, stop_on_stall, why):
    opened = faulty_robots(monkeypatch, r1=Faults(wheel_stall=(0.0, 1e9)))  # r1's wheel blocked for good
    config = load_learn_config(real_robots_yaml(tmp_path, safety={"stop_on_stall": stop_on_stall})).run
    env = FormationEnv(config, steps=20, run_dir=tmp_path / "env", placement="drive")
    with pytest.raises(HomingFailed) as failure:
        env.reset(seed=0, options={"starts": [[0.3, 0.2, 0.3], [-1.3, -1.4, -0.3]]})
    line = str(failure.value)
    assert "\n" not in line and line.startswith(why) and "r1 at (-1.00, -1.50 m, 0 deg)" in line, line
    for name, robot in opened[0].fleet.robots.items():
        assert_stopped_for_good(robot.firmware, name)
    rows = ticks(tmp_path / "env" / "episode-0001" / "homing")  # the drive is on record up to its stop
    assert rows and float(rows[-1]["r1.v_cmd"]) == 0.0
    env.close()


def test_learn_says_a_failed_reset_in_one_line_and_keeps_the_episodes_done(tmp_path, monkeypatch, capsys):
    faulty_robots(monkeypatch, r1=Faults(wheel_stall=(45.0, 1e9)))  # after the first episode's drive and run
    path = real_robots_yaml(tmp_path, steps=40)
    code = main(["learn", str(path), "--fast", "--episodes", "3", "--out", str(tmp_path / "l")])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 1 and len(lines) == 1, err
    assert lines[0].startswith("p3dx-hil learn: learning stopped: episode 2 could not start: homing r")
    assert ": stall on r1" in lines[0] and "every robot stopped" in lines[0]
    summary = json.loads((tmp_path / "l" / "summary.json").read_text())
    assert summary["episodes"] == 1 and (tmp_path / "l" / "learned.npz").is_file()
    assert (tmp_path / "l" / "episodes" / "episode-0001" / "ticks.csv").is_file()


def test_drive_is_one_process_s_placement_not_a_peer_s():
    with pytest.raises(ValueError, match="not with peers"):
        FormationEnv(load_learn_config(TWO).run, placement="drive", part=Part.agent("r0", object()))  # type: ignore[arg-type]


def test_a_session_s_robots_stopped_for_good_end_learning_in_one_line(tmp_path, monkeypatch, capsys):
    faulty_robots(monkeypatch, r1=Faults(sip_stall=(30.0, 33.0)))  # r1 silent in the first episode (after its drive)
    path = real_robots_yaml(tmp_path, steps=100)
    code = main(["learn", str(path), "--fast", "--episodes", "3", "--out", str(tmp_path / "l")])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(lines) == 1, lines
    assert lines[0].startswith("p3dx-hil learn: learning stopped: episode 2 could not start: r0, r1 stopped for good "
                               "(stale link on r1"), lines[0]
    assert json.loads((tmp_path / "l" / "summary.json").read_text())["episodes"] == 1


def test_learn_with_robot_refuses_drive_in_one_line(tmp_path, capsys):
    code = main(["learn", str(real_robots_yaml(tmp_path)), "--robot", "r0", "--out", str(tmp_path / "l")])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "learning.reset: found 'drive', allowed auto or manual with --robot" in lines[0]
    assert not (tmp_path / "l").exists()
