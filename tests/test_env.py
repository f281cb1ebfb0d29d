"""The formation as a PettingZoo environment: the run loop driven by a learner's actions, on embedded robots."""

from __future__ import annotations

import math
import os
import re
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test

from controllers.pretrained import load_pretrained
from drivers.clock import SimClock
from drivers.sip import Command
from p3dx_hil.compose.runner import run_experiment
from p3dx_hil.config.run import default_config, load_run_config
from p3dx_hil.learning.actions import BadAction
from p3dx_hil.learning.env import EpisodeOver, FormationEnv, observations

FOUR = "configs/run/four_robot_sim.yaml"


def shipped_actions(obs, config):
    """The shipped actor's u_i on each agent's own error, as the deployed policy computes it."""
    policy = load_pretrained(config.controller).policy()
    return {a: -policy.k_q * o[:2].astype(float) - policy.k_p * o[2:4].astype(float) for a, o in obs.items()}


def nominal(config):
    return {"starts": [rc.start_pose for rc in config.robots], "emulator_seed": config.emulator.seed}


@pytest.mark.parametrize("config", [None, FOUR], ids=["2 robots", "4 robots"])
def test_pettingzoo_parallel_api(tmp_path, config):
    env = FormationEnv(config, steps=40, run_dir=tmp_path)
    parallel_api_test(env, num_cycles=60)
    env.close()
    assert sorted(p.name for p in tmp_path.iterdir())[:2] == ["episode-0001", "episode-0002"]


def test_pettingzoo_seed_test(tmp_path):
    seed_test = pytest.importorskip("pettingzoo.test.seed_test")
    runs = iter(range(10))
    seed_test.parallel_seed_test(lambda: FormationEnv(steps=30, run_dir=tmp_path / str(next(runs))), num_cycles=30)


def rollout(env, seed, steps):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(7)
    trace = []
    for _ in range(steps):
        actions = {a: rng.uniform(-0.5, 0.5, 2) for a in env.agents}
        obs, rewards, *_ = env.step(actions)
        trace.append((np.concatenate(list(obs.values())), tuple(rewards.values())))
    return trace


def test_a_seeded_reset_gives_the_same_episode_and_another_seed_another(tmp_path):
    env = FormationEnv(steps=50, run_dir=tmp_path)
    first, again, other = rollout(env, 3, 20), rollout(env, 3, 20), rollout(env, 4, 20)
    env.close()
    for (o1, r1), (o2, r2) in zip(first, again, strict=True):
        assert np.array_equal(o1, o2) and r1 == r2
    assert not np.allclose(first[0][0], other[0][0])  # other starts


def test_the_starts_are_the_config_s_plus_a_seeded_spread_placed_by_sim_set_pose(tmp_path):
    env = FormationEnv(steps=5, run_dir=tmp_path, spread=(0.2, 0.3))
    env.reset(seed=11)
    config = env.config
    for rc in config.robots:
        truth = env.fleet.robots[rc.name].true_world_pose()
        assert math.dist(truth[:2], rc.start_pose[:2]) <= 0.2 * math.sqrt(2) + 1e-3
        assert env.fleet.robots[rc.name].firmware.commands(Command.SIM_SET_POSE)
    env.close()


def test_the_shipped_actor_through_the_env_reproduces_run_fast(tmp_path):
    config = replace(default_config(), steps=120, cycle="timer")  # the env decides for all robots at once
    result, _ = run_experiment(config, clock=SimClock(), run_dir=tmp_path / "run")
    env = FormationEnv(config, run_dir=tmp_path / "env")
    obs, _ = env.reset(options=nominal(config))
    while env.agents:
        obs, *_ = env.step(shipped_actions(obs, config))
    env.close()
    assert env.stop_reason == result.stop_reason == "completed"
    ran = (tmp_path / "run" / "ticks.csv").read_text()
    stepped = (tmp_path / "env" / "episode-0001" / "ticks.csv").read_text()
    assert len(ran.splitlines()) == 121 and stepped == ran


def test_rewards_are_minus_eq5_on_the_errors_acted_on(tmp_path):
    env = FormationEnv(steps=10, run_dir=tmp_path)
    obs, _ = env.reset(seed=0)
    u = {"r0": np.array([0.1, -0.2]), "r1": np.array([0.0, 0.3])}
    _, rewards, *_ = env.step(u)
    env.close()
    linked = obs["r0"][4]  # r1 is r0's neighbour (1 m apart, inside the range)
    effort = {a: float(np.sum(v * v)) for a, v in u.items()}
    for a, b in (("r0", "r1"), ("r1", "r0")):
        e = obs[a][:4].astype(float)
        assert rewards[a] == pytest.approx(-(np.sum(e * e) + effort[a] + 0.3 * linked * effort[b]), rel=1e-6)


def test_observation_layout():
    errors = np.arange(12, dtype=float).reshape(3, 4)
    adjacency = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], float)
    obs = observations(errors, adjacency)
    assert obs.shape == (3, 14)
    assert obs[0].tolist() == [0, 1, 2, 3, 1, 4, 5, 6, 7, 0, 0, 0, 0, 0]
    assert obs[1].tolist() == [4, 5, 6, 7, 1, 0, 1, 2, 3, 1, 8, 9, 10, 11]


def assert_every_robot_stopped(env):
    """Each robot got VEL 0, RVEL 0, ENABLE 0 and CLOSE within a cycle of the stop, and nothing that moves
    after them (judged in the order the firmware received them, not by the clock)."""
    t_stop = env.result.halted_at
    for name, robot in env.fleet.robots.items():
        log = robot.firmware.commands(since=t_stop - 1e-9)
        kinds = [(c.command, c.int_arg()) for _, c in log]
        assert (Command.ENABLE, 0) in kinds and (Command.CLOSE, 1) in kinds, name
        first_stop = kinds.index((Command.ENABLE, 0))
        assert log[kinds.index((Command.CLOSE, 1))][0] <= t_stop + 0.1 + 1e-9, name
        assert kinds[first_stop - 2:first_stop] == [(Command.VEL, 0), (Command.RVEL, 0)], name
        moving = [k for k in kinds[first_stop:] if k[0] in (Command.VEL, Command.RVEL) and k[1]]
        assert not moving, f"{name} was commanded to move after the stop: {moving}"


def test_a_non_finite_action_stops_the_robots_and_a_step_after_it_is_refused(tmp_path):
    env = FormationEnv(steps=50, run_dir=tmp_path)
    env.reset(seed=0)
    env.step({"r0": [0.1, 0.0], "r1": [0.1, 0.0]})
    _, _, terminated, truncated, _ = env.step({"r0": [math.nan, 0.0], "r1": [0.0, 0.0]})
    assert terminated == {"r0": True, "r1": True} and not any(truncated.values()) and env.agents == []
    assert "non-finite" in env.stop_reason
    assert_every_robot_stopped(env)
    with pytest.raises(EpisodeOver, match=r"non-finite.*reset"):
        env.step({"r0": [0.0, 0.0], "r1": [0.0, 0.0]})
    env.reset(seed=1)  # a new episode drives again
    env.step({"r0": [0.1, 0.0], "r1": [0.1, 0.0]})
    env.close()
    assert env.stop_reason == "closed"
    assert_every_robot_stopped(env)


def test_a_collision_course_terminates_on_the_safety_distance(tmp_path):
    config = default_config()
    env = FormationEnv(config, steps=300, run_dir=tmp_path)
    env.reset(options=nominal(config))
    toward = {"r0": np.array([-2.0, -3.0]), "r1": np.array([2.0, 3.0])}  # r0 starts up and right of r1
    terminated = {"r0": False}
    while env.agents:
        _obs, _, terminated, _, _ = env.step(toward)
    assert terminated["r0"] and "safety distance" in env.stop_reason
    assert_every_robot_stopped(env)
    env.close()


def test_ctrl_c_during_a_step_stops_every_robot(tmp_path):
    class CtrlC:
        def on_tick(self, tick):
            if tick.step == 5:
                raise KeyboardInterrupt

        def on_event(self, t, kind, text):
            pass

        def close(self, final, reason):
            pass

    env = FormationEnv(steps=50, run_dir=tmp_path, listeners=[CtrlC()])
    env.reset(seed=0)
    with pytest.raises(KeyboardInterrupt):
        for _ in range(10):
            env.step({"r0": [0.2, 0.0], "r1": [0.2, 0.0]})
    assert env.stop_reason == "interrupted (Ctrl-C)"
    assert_every_robot_stopped(env)


def test_four_robot_config_loads_from_a_path(tmp_path):
    env = FormationEnv(FOUR, steps=3, run_dir=tmp_path)
    obs, _ = env.reset(seed=0)
    assert env.possible_agents == [r.name for r in load_run_config(FOUR).robots]
    assert all(o.shape == (19,) for o in obs.values())
    assert env.state().shape == (16,)
    env.close()


def test_a_persistent_session_keeps_its_robots_and_places_them_by_sim_set_pose(tmp_path):
    """As on AMRISim (one client per robot per run): one connection for every episode, each episode's starts
    reached by SIM_SET_POSE with the robots standing, their odometry anchored there."""
    env = FormationEnv(steps=30, run_dir=tmp_path, persistent=True, spread=(0.3, 0.3))
    for seed in (1, 2, 3):
        env.reset(seed=seed)
        starts = [rc.start_pose for rc in env.experiment.config.robots]
        for rc, start in zip(env.config.robots, starts, strict=True):
            firmware = env.fleet.robots[rc.name].firmware
            truth = env.fleet.robots[rc.name].true_world_pose()
            assert math.dist(truth[:2], start[:2]) < 0.002 and abs(truth[2] - start[2]) < math.radians(1)
        state = {r.name: r.tracker.state for r in env.experiment.robots}
        for rc, start in zip(env.config.robots, starts, strict=True):
            assert math.dist((state[rc.name].x, state[rc.name].y), start[:2]) < 0.002
        while env.agents:
            env.step({"r0": [0.3, 0.0], "r1": [0.3, 0.0]})
        assert env.stop_reason == "completed"
    for rc in env.config.robots:
        firmware = env.fleet.robots[rc.name].firmware
        assert all(t < 1.0 for t, _ in firmware.commands(Command.OPEN))  # one session, opened at the start
        assert len(firmware.commands(Command.SIM_SET_POSE)) == 3  # on connect, then before episodes 2 and 3
        assert not firmware.commands(Command.CLOSE, since=1.0)  # the episodes' ends left the robots standing
    env.close()
    for rc in env.config.robots:
        assert env.fleet.robots[rc.name].firmware.commands(Command.CLOSE)  # the session's end closed them


def test_manual_placement_says_where_each_robot_goes_and_waits(tmp_path):
    asked = []
    env = FormationEnv(steps=5, run_dir=tmp_path, persistent=True, placement="manual", ask=asked.append)
    env.reset(seed=0)
    env.step({})
    first = env.experiment.last_tick if env.experiment is not None else None  # the episode's first tick
    while env.agents:
        env.step({})
    env.reset(seed=1)
    env.close()
    # the first episode too: the robots connect where the config says they stand, then go where they are told
    assert len(asked) == 2 and "episode 1: put r0 at x" in asked[0] and "episode 2: put r0 at x" in asked[1]
    told = re.search(r"r0 at x (-?[\d.]+) m, y (-?[\d.]+) m", asked[0])
    assert told and first is not None
    assert (first.robots[0].x, first.robots[0].y) == pytest.approx((float(told[1]), float(told[2])), abs=0.006)
    assert (float(told[1]), float(told[2])) != pytest.approx(env.config.robots[0].start_pose[:2], abs=0.01)


def test_a_safety_stop_ends_a_persistent_session(tmp_path):
    env = FormationEnv(steps=50, run_dir=tmp_path, persistent=True)
    env.reset(seed=0)
    env.step({"r0": [math.nan, 0.0]})
    assert_every_robot_stopped(env)
    with pytest.raises(EpisodeOver, match="stopped for good"):
        env.reset(seed=1)
    env.close()


def test_the_readme_example_evaluates_a_policy_through_the_env(tmp_path, monkeypatch, capsys):
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    section = readme.split("## The robots as a multi-agent RL environment", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "readme_env_example"}
    exec(compile(code, "README.md", "exec"), namespace)
    env = namespace["env"]
    assert env.stop_reason == "completed" and set(namespace["returns"]) == {"r0", "r1"}
    assert all(r < 0 for r in namespace["returns"].values())  # minus a cost
    assert (tmp_path / "runs" / "env-example" / "episode-0001" / "ticks.csv").is_file()
    assert capsys.readouterr().out.startswith("completed {")


# -- the RL community's pipelines (issue 28) -------------------------------------------------------------------


def test_copies_pickle_and_step_through_supersuit_s_vector_envs(tmp_path):
    ss = pytest.importorskip("supersuit", reason="supersuit not installed (the test extra has it)")
    import pickle

    env = FormationEnv(steps=40, run_dir=tmp_path, seed=3)
    copy = pickle.loads(pickle.dumps(env))
    assert copy.possible_agents == env.possible_agents and copy.run_dir == tmp_path / "copy-1"
    copy.close()
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0, base_class="gymnasium")
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (4, 9)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(300):
        obs, rewards, terminated, truncated, _ = venv.step(rng.uniform(-0.8, 0.8, (4, 2)).astype(np.float32))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards))
        ends += int(np.sum(terminated | truncated))
    venv.close()
    assert ends >= 2 * 7  # every copy's agents through 7 episodes of 40 steps
    # each copy recorded its own episodes: none written over another's
    episodes = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.glob("copy-*/episode-0001"))
    assert episodes == ["copy-2/episode-0001", "copy-3/episode-0001"]
    assert (tmp_path / "copy-2" / "episode-0001" / "ticks.csv").read_text() != \
        (tmp_path / "copy-3" / "episode-0001" / "ticks.csv").read_text()


def test_the_last_step_observes_the_tick_its_actions_led_to(tmp_path):
    actions = {"r0": np.array([0.3, 0.1]), "r1": np.array([0.2, -0.1])}
    short, longer = FormationEnv(steps=12, record=False), FormationEnv(steps=13, record=False)
    short.reset(seed=5)
    longer.reset(seed=5)
    for _ in range(11):
        before, *_ = short.step(actions)
        longer.step(actions)
    last, _, _, truncated, infos = short.step(actions)
    following, *_ = longer.step(actions)
    assert all(truncated.values()) and infos["r0"]["TimeLimit.truncated"]
    for a in actions:
        assert not np.allclose(last[a], before[a])  # not the tick acted on again
        assert np.array_equal(last[a], following[a])  # the next tick, as a longer episode senses it
    assert np.array_equal(short.state(), longer.state())
    short.close()
    longer.close()


def test_a_second_env_on_a_live_env_s_run_dir_records_in_its_own_subfolder(tmp_path, caplog):
    """Two envs of one process given one folder (a training and an evaluation env): the second records in
    RUN_DIR/env-2/ and says so in one line, so neither writes over the other's episode-0001; once the first is
    closed, its folder is free again. A record=False env claims nothing."""
    first = FormationEnv(steps=5, run_dir=tmp_path)
    unrecorded = FormationEnv(steps=5, run_dir=tmp_path, record=False)
    with caplog.at_level("WARNING", logger="p3dx_hil.learning.env"):
        second = FormationEnv(steps=5, run_dir=tmp_path)
    assert first.run_dir == tmp_path and second.run_dir == tmp_path / "env-2" and unrecorded.run_dir == tmp_path
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1 and "another live env" in said[0] and str(tmp_path / "env-2") in said[0]
    for env, seed in ((first, 1), (second, 2)):
        env.reset(seed=seed)
        while env.agents:
            env.step({})
    ticks = [(folder / "episode-0001" / "ticks.csv").read_text() for folder in (tmp_path, tmp_path / "env-2")]
    assert ticks[0] != ticks[1]
    third = FormationEnv(steps=5, run_dir=tmp_path)
    assert third.run_dir == tmp_path / "env-3"  # both still live
    first.close()
    fourth = FormationEnv(steps=5, run_dir=tmp_path)
    assert fourth.run_dir == tmp_path  # the first's, let go at its close
    for env in (second, third, fourth, unrecorded):
        env.close()


def episode_return(env, policy, seed=None, options=None):
    obs, _ = env.reset(seed=seed, options=options)
    total = 0.0
    while env.agents:
        obs, rewards, _, _, infos = env.step(policy(obs))
        assert all(math.isfinite(r) for r in rewards.values())
        total += sum(rewards.values())
    return total, obs, infos


def test_a_crash_costs_more_than_doing_nothing(tmp_path):
    env = FormationEnv(steps=200, record=False)
    zero, _, zero_infos = episode_return(env, lambda obs: {}, options=nominal(env.config))
    obs, _ = env.reset(options=nominal(env.config))
    toward = {"r0": np.array([-2.0, -3.0]), "r1": np.array([2.0, 3.0])}  # r0 starts up and right of r1
    crash, steps = 0.0, 0
    while env.agents:
        before = obs
        obs, rewards, _, _, infos = env.step(toward)
        crash, steps = crash + sum(rewards.values()), steps + 1
    env.close()
    assert zero_infos["r0"]["TimeLimit.truncated"] and "stop" not in zero_infos["r0"]
    assert infos["r0"]["stop_kind"] == "safety distance" and not infos["r0"]["TimeLimit.truncated"]
    assert steps < 100 and infos["r0"]["stop_cost"] == pytest.approx(env.stop_cost * (200 - steps))
    assert crash < zero  # the stop's charge: driving into the supervisor never pays
    assert not np.allclose(obs["r0"], before["r0"])  # standing where stopped, a tick on


def test_a_stop_charges_what_the_constructor_says(tmp_path):
    env = FormationEnv(steps=50, record=False, stop_cost=0.0)
    env.reset(seed=0)
    _, rewards, terminated, _, infos = env.step({"r0": [math.nan, 0.0]})
    assert all(terminated.values()) and infos["r0"]["stop_kind"] == "non-finite command"
    assert all(math.isfinite(r) and r <= 0 for r in rewards.values()) and infos["r0"]["stop_cost"] == 0.0
    env.close()


def test_state_space_holds_the_state_from_reset_to_after_the_end():
    env = FormationEnv(steps=5, record=False)
    with pytest.raises(EpisodeOver, match="before the first reset"):
        env.state()
    env.reset(seed=0)
    assert env.state_space.contains(env.state()) and np.any(env.state() != 0)
    while env.agents:
        env.step({})
        assert env.state_space.contains(env.state())
    assert env.state_space.shape == (8,)
    env.close()


def test_rgb_array_frames_show_the_robots_moving_and_unknown_modes_are_refused():
    with pytest.raises(ValueError, match=r"render_mode='human'.*ansi, rgb_array"):
        FormationEnv(render_mode="human")
    env = FormationEnv(steps=30, record=False, render_mode="rgb_array")
    assert env.render() is None  # nothing sensed yet
    env.reset(seed=0)
    first = env.render()
    assert isinstance(first, np.ndarray) and first.shape == (400, 400, 3) and first.dtype == np.uint8
    assert len(np.unique(first.reshape(-1, 3), axis=0)) >= 5  # floor, grid, two robots, the reference
    for _ in range(20):
        env.step({"r0": [0.8, 0.0], "r1": [0.8, 0.0]})
    later = env.render()
    env.close()
    moved = np.any(first != later, axis=2).mean()
    assert 0.002 < moved < 0.5
    text = FormationEnv(steps=3, record=False, render_mode="ansi")
    text.reset(seed=0)
    assert text.render().startswith("episode 1 step 0: r0 (")
    text.close()


def test_bad_actions_are_refused_naming_the_agent_before_any_robot_moves(tmp_path):
    env = FormationEnv(steps=20, run_dir=tmp_path)
    env.reset(seed=0)
    env.step({"r0": [0.1, 0.0], "r1": [0.1, 0.0]})
    sent = {n: len(r.firmware.commands()) for n, r in env.fleet.robots.items()}
    bad = [([0.1, 0.2], r"actions must be a dict"), ({"r0": [0.1, 0.2, 0.3]}, r"actions\['r0'\]: shape \(3,\), expected \(2,\)"),
           ({"r1": [[0.1, 0.2]]}, r"actions\['r1'\]: shape \(1, 2\), expected \(2,\)"),
           ({"r0": [0.1, 0.2], "r2": [0.0, 0.0]}, r"actions\['r2'\]: no such agent \(agents: r0, r1\)"),
           ({"r0": ["a", 0.0]}, r"actions\['r0'\]: .* is not numbers")]
    for actions, message in bad:
        with pytest.raises(BadAction, match=message):
            env.step(actions)
    assert {n: len(r.firmware.commands()) for n, r in env.fleet.robots.items()} == sent  # nothing went out
    assert env.agents == ["r0", "r1"]
    env.step({"r0": [0.1, 0.0], "r1": [0.1, 0.0]})  # the episode goes on
    env.close()
    with pytest.raises(KeyError, match="'nope': no such agent"):
        env.observation_space("nope")


def test_random_actions_in_the_box_are_mostly_not_clamped():
    env = FormationEnv(steps=100, record=False)
    env.reset(seed=0)
    space, clamped, ticks = env.action_space("r0"), 0, 0
    space.seed(0)
    while env.agents:
        *_, infos = env.step({a: space.sample() for a in env.agents})
        clamped += sum(infos[a]["clamped"] for a in infos)
        ticks += len(infos)
    env.close()
    assert clamped / ticks < 0.5


def test_constructor_arguments_an_rl_user_sets_in_code(tmp_path, monkeypatch):
    for steps in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match=r"steps=.*an integer >= 1"):
            FormationEnv(steps=steps)
    three = FormationEnv(robots=3, steps=4, record=False)
    obs, infos = three.reset(seed=1)
    assert three.possible_agents == ["r0", "r1", "r2"] and obs["r2"].shape == (14,)
    assert "episode" not in infos["r0"] and infos["r0"]["episode_index"] == 1  # "episode" is Monitor's
    three.close()
    first, again = FormationEnv(steps=5, record=False, seed=9), FormationEnv(steps=5, record=False, seed=9)
    assert np.array_equal(first.reset()[0]["r1"], again.reset()[0]["r1"])
    first.close()
    again.close()
    learn = FormationEnv("configs/learn/two_robot.yaml", record=False)
    assert learn.config.steps == 300 and learn.arena == (-4.0, -5.0, 6.0, 4.0) and learn.cost.q_weight == 2.0
    monkeypatch.chdir(tmp_path)
    unrecorded = FormationEnv(steps=5, record=False)
    unrecorded.reset(seed=0)
    while unrecorded.agents:
        unrecorded.step({})
    unrecorded.close()
    assert unrecorded.result.summary["finished"] and not any(tmp_path.iterdir())  # no folder at all


def test_a_closed_env_is_garbage_collected():
    import gc
    import weakref

    env = FormationEnv(steps=5, record=False)
    env.reset(seed=0)
    env.step({})
    env.observation_space("r0"), env.action_space("r1")
    env.close()
    ref = weakref.ref(env)
    del env
    gc.collect()
    assert ref() is None


def test_an_env_left_open_at_exit_closes_its_episode_with_the_reason(tmp_path):
    import json
    import subprocess
    import sys

    script = tmp_path / "left_open.py"
    script.write_text(textwrap.dedent(f"""
        from p3dx_hil.learning.env import FormationEnv

        env = FormationEnv(steps=100, run_dir={str(tmp_path / 'env')!r})
        env.reset(seed=1)
        for _ in range(5):
            env.step({{a: (0.1, 0.0) for a in env.agents}})
    """))
    root = str(Path(__file__).resolve().parents[1])  # this checkout's package, whatever is installed
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])})
    assert done.returncode == 0 and "Exception ignored" not in done.stderr, done.stderr
    summary = json.loads((tmp_path / "env" / "episode-0001" / "summary.json").read_text())
    assert summary["finished"] and summary["stop_reason"] == "closed at exit (the env was never closed)"


@pytest.mark.slow
@pytest.mark.timeout(2400)  # training: 6-9 minutes on 2 cores
def test_ppo_through_supersuit_learns_not_to_crash():
    """The standard recipe, unchanged, trained as the benchmark (300k samples): no episode of its policy ends on a
    safety stop. Three trainings of it (seeds 0-2) each completed 10 of 10 evaluation episodes; at 150k one of five
    learned to drift the robots together (docs/rl-environment.md)."""
    ss = pytest.importorskip("supersuit")
    sb3 = pytest.importorskip("stable_baselines3", reason="the rl-baselines extra: pip install -e '.[rl-baselines]'")
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    set_random_seed(0)
    env = FormationEnv(steps=200, record=False, seed=0)
    venv = VecNormalize(VecMonitor(ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0,
                                                         base_class="stable_baselines3")))
    model = sb3.PPO("MlpPolicy", venv, n_steps=512, batch_size=256, verbose=1)
    model.learn(300_000)
    venv.training = False
    evaluation = FormationEnv(steps=200, record=False)
    for seed in range(1000, 1005):
        obs, _ = evaluation.reset(seed=seed)
        while evaluation.agents:
            names = list(obs)
            actions, _ = model.predict(venv.normalize_obs(np.stack([obs[a] for a in names])), deterministic=True)
            obs, _, _, _, infos = evaluation.step(dict(zip(names, actions, strict=True)))
        assert infos["r0"].get("stop_kind") != "safety distance", (seed, evaluation.stop_reason)
    evaluation.close()
