"""Learning by experience (`p3dx-hil learn`): episodes of the paper's local step and gossip on embedded
robots, lock-step; the learning folder, determinism, the gossip, safety as run, the CLI's bad input.

The acceptance tests learn on the configs' budgets (200 episodes or the stop rule: some 30); the slow-marked
one fine-tunes on AMRISim's lag (`pytest -m slow tests/test_learn.py`).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("pettingzoo")

from mcap.reader import make_reader

import controllers.experience as learner_module
import p3dx_hil.config.learn as learn_config_module
import p3dx_hil.learning.session as learn_module
from controllers.actor_critic import make_basis
from controllers.pretrained import load_pretrained
from controllers.scenarios import get_scenario
from drivers.clock import SimClock
from drivers.sip import Command
from p3dx_hil.cli import main
from p3dx_hil.compose.runner import run_experiment
from p3dx_hil.config.learn import excitation_limit, load_learn_config
from p3dx_hil.config.run import load_run_config
from p3dx_hil.core.team import DEAD_TIME_PRIOR
from p3dx_hil.learning.env import FormationEnv
from p3dx_hil.learning.session import learn

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
TWO, FOUR = CONFIGS / "learn" / "two_robot.yaml", CONFIGS / "learn" / "four_robot.yaml"
FOLDER = ("config.json", "episodes.csv", "learning.mcap", "learned.npz", "learned.json", "summary.json",
          "learning.png", "state.json")
EPISODE_FOLDER = ("config.yaml", "events.log", "summary.json", "ticks.csv")
V_CAP_MM_S, W_CAP_DEG_S = 400, math.floor(math.degrees(0.4))  # the clamp on the wire: VEL mm/s, RVEL whole deg/s


def learn_yaml(tmp_path: Path, base: Path = TWO, name: str = "learn.yaml", top: dict | None = None, **learning) -> Path:
    """A copy of a shipped learn config with some keys of its learning block (and of the top level) replaced."""
    data = yaml.safe_load(base.read_text())
    data["learning"].update(learning)
    data.update(top or {})
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def cli(capsys, *argv) -> tuple[int, str, str]:
    code = main(["learn", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def deploy_config(tmp_path: Path, actor: Path | str, name: str, steps: int | None, base: Path = TWO) -> Path:
    """The learn config's run config (its robots, emulator, clamp) deploying `actor`: `controller: ACTOR`."""
    data = yaml.safe_load(base.read_text())
    del data["learning"]
    data.update(controller=str(actor), **({} if steps is None else {"steps": steps}))
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def learned_weights(folder: Path) -> np.ndarray:
    """Every agent's [critic | actor] of a learning folder's learned.npz."""
    with np.load(folder / "learned.npz") as f:
        return np.hstack([f["critic"], f["actor"]])


@pytest.mark.parametrize("path", sorted((CONFIGS / "learn").glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_learn_config_loads_and_every_line_is_commented(path):
    config = load_learn_config(path)
    assert len(config.run.robots) == get_scenario(config.training.scenario).size
    assert config.run.limits.v_max <= 0.4 and config.run.limits.w_max <= 0.4 and config.arena is not None
    for n, line in enumerate(path.read_text().splitlines(), 1):
        assert not line.strip() or "#" in line, f"{path.name}:{n} has no comment"


def test_a_short_session_writes_the_learning_folder_and_its_actor_deploys(tmp_path):
    config = load_learn_config(learn_yaml(tmp_path, steps=80))
    result = learn(config, tmp_path / "learned", episodes=3)
    out = result.out_dir
    assert result.stopped is None and [r.episode for r in result.records] == [1, 2, 3]
    assert all((out / name).stat().st_size > 0 for name in FOLDER)
    for episode in ("episode-0001", "episode-0002", "episode-0003"):
        assert all((out / "episodes" / episode / name).is_file() for name in EPISODE_FOLDER), episode
        ticks = (out / "episodes" / episode / "ticks.csv").read_text().splitlines()
        assert len(ticks) == 81  # header + the episode's 80 ticks
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert [int(r["episode"]) for r in rows] == [1, 2, 3] and {r["ended"] for r in rows} == {"completed"}
    with (out / "learning.mcap").open("rb") as f:
        messages = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["/learning/episode"])]
    assert [m["episode"] for m in messages] == [1, 2, 3]
    assert messages[-1]["weights"] == result.records[-1].weights

    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 3 and summary["stopped"] is None and summary["ended"] == {"completed": 3}
    assert summary["weight_disagreement"] <= 1e-6 and 0.95 < summary["cost_over_lqr"] < 1.5
    actor = load_pretrained(out / "learned.npz")
    assert actor.gains == pytest.approx((summary["k_q"], summary["k_p"]), rel=1e-12)
    assert actor.scenario.name == "two_robot_1m"
    assert actor.gains != pytest.approx(load_pretrained("two_robot_1m").gains, rel=1e-3)  # it is not the shipped one
    provenance = json.loads((out / "learned.json").read_text())["learned_on"]
    assert provenance["episodes"] == 3 and sorted(provenance["robots"]) == ["r0", "r1"]
    # the dead times the last episode identified (as its run's summary says), not the prior it started from
    last = json.loads((out / "episodes" / "episode-0003" / "summary.json").read_text())["links"]
    assert {n: r["dead_time_s"] for n, r in provenance["robots"].items()} == {n: last[n]["dead_time_s"] for n in last}
    assert all(r["dead_time_s"] != pytest.approx(DEAD_TIME_PRIOR) for r in provenance["robots"].values())

    run = load_run_config(str(deploy_config(tmp_path, out / "learned.npz", "deploy", steps=100)))
    ran, _ = run_experiment(run, clock=SimClock(), run_dir=tmp_path / "run")
    assert ran.stop_reason == "completed" and ran.steps == 100
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["finished"] is True


def test_a_session_is_deterministic_for_its_seed_and_resume_goes_on_as_if_never_stopped(tmp_path, capsys):
    path = learn_yaml(tmp_path)
    common = ("--fast", "--steps", 40)
    assert cli(capsys, path, *common, "--episodes", 4, "--out", tmp_path / "a")[0] == 0
    assert cli(capsys, path, *common, "--episodes", 2, "--out", tmp_path / "b")[0] == 0
    straight = [r["weights"] for r in json.loads((tmp_path / "a" / "state.json").read_text())["records"]]
    assert np.abs(np.array(straight[1]) - learned_weights(tmp_path / "b")).max() <= 1e-12  # two sessions, one seed
    code, out, _ = cli(capsys, path, *common, "--episodes", 4, "--resume", tmp_path / "b")
    assert code == 0 and "episode 3/4" in out and "episode 2/4" not in out
    assert len(list((tmp_path / "b" / "episodes").iterdir())) == 4
    a, b = learned_weights(tmp_path / "a"), learned_weights(tmp_path / "b")
    assert np.abs(a - b).max() <= 1e-12
    assert (tmp_path / "a" / "episodes.csv").read_text() == (tmp_path / "b" / "episodes.csv").read_text()
    initial = np.tile(make_basis("isotropic3").lift(np.array([1.5, 1.0, 1.0])), (2, 2))
    assert np.abs(a - initial).max() > 1e-3  # it learned something
    other = learn_yaml(tmp_path, name="other.yaml", seed=1)
    assert cli(capsys, other, *common, "--episodes", 2, "--out", tmp_path / "c")[0] == 0
    assert np.abs(np.array(straight[1]) - learned_weights(tmp_path / "c")).max() > 1e-6  # another seed, other weights


def test_the_stop_rule_ends_a_session_once_the_actor_settles_and_resume_has_nothing_left(tmp_path, capsys):
    """`train`'s rule on the episodes' mean actors: with a window of 2 it can end the session after episode 4
    at the earliest, and does so at a tolerance the actor's moves are within, never at one they are not."""
    common = ("--fast", "--steps", 30)
    loose = learn_yaml(tmp_path, name="loose.yaml", stop_window=2, stop_tolerance=0.5)
    code, out, _ = cli(capsys, loose, *common, "--episodes", 8, "--out", tmp_path / "a")
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert code == 0 and summary["settled"] and summary["episodes"] == 4 and "(settled)" in out
    means = [np.array(r["weights"])[:, 3:].mean(0) for r in json.loads((tmp_path / "a" / "state.json").read_text())["records"]]
    moved = np.linalg.norm(np.mean(means[2:], 0) - np.mean(means[:2], 0)) / np.linalg.norm(np.mean(means[:2], 0))
    assert 0 < moved < 0.5  # what the rule measured
    code, out, _ = cli(capsys, loose, *common, "--episodes", 8, "--resume", tmp_path / "a")
    assert code == 0 and "episode 5/8" not in out and len(list((tmp_path / "a" / "episodes").iterdir())) == 4
    tight = learn_yaml(tmp_path, name="tight.yaml", stop_window=2, stop_tolerance=float(moved / 2))
    assert cli(capsys, tight, *common, "--episodes", 4, "--out", tmp_path / "b")[0] == 0
    assert not json.loads((tmp_path / "b" / "summary.json").read_text())["settled"]


class GossipLog:
    """Every gossip of a session: the weights before it, the consensus matrix and the weights after."""

    def __init__(self, monkeypatch) -> None:
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        real = learner_module.ConsensusStep.update

        def update(step, e, u, p_rate):
            real(step, e, u, p_rate)
            self.calls.append((step.local, step.terms.consensus.copy(), step.weights))

        monkeypatch.setattr(learner_module.ConsensusStep, "update", update)


def spread(w: np.ndarray) -> float:
    return float(np.max(w.max(0) - w.min(0)))


def test_on_two_robots_every_gossip_leaves_the_agents_agreeing(tmp_path, monkeypatch):
    log = GossipLog(monkeypatch)
    result = learn(load_learn_config(learn_yaml(tmp_path, steps=80)), tmp_path / "l", episodes=2)
    assert len(log.calls) == sum(r.learned for r in result.records) > 20  # a gossip a tick learned from
    assert max(spread(after) for _, _, after in log.calls) <= 1e-6
    assert max(spread(before) for before, _, _ in log.calls) > 1e-4  # the local steps do pull them apart
    assert all(r.disagreement <= 1e-6 for r in result.records)


def test_on_four_robots_the_gossip_keeps_the_mean_never_widens_and_agrees_once_all_are_in_range(tmp_path, monkeypatch):
    """max_degree on a graph that is not complete is not one exact average: each gossip keeps the agents'
    mean and leaves every weight within the range the local steps gave (a convex combination); once every
    robot is in range of every other it is the exact average."""
    log = GossipLog(monkeypatch)
    result = learn(load_learn_config(learn_yaml(tmp_path, FOUR, steps=300, seed=1)), tmp_path / "l", episodes=1)
    complete = incomplete = 0
    for before, consensus, after in log.calls:
        assert np.abs(after.mean(0) - before.mean(0)).max() <= 1e-12
        assert np.all(after.max(0) <= before.max(0) + 1e-12) and np.all(after.min(0) >= before.min(0) - 1e-12)
        if np.all(consensus > 0):
            complete += 1
            assert spread(after) <= 1e-6
        else:
            incomplete += 1
    assert complete and incomplete  # the robots start out of range (up to 6.6 m apart) and gather
    assert result.records[0].disagreement <= 1e-6


def test_every_command_of_learning_stays_inside_the_clamp(tmp_path, monkeypatch):
    fleets = []

    class Watched(FormationEnv):
        def reset(self, seed=None, options=None):
            out = super().reset(seed=seed, options=options)
            fleets.append(self.fleet)
            return out

    monkeypatch.setattr(learn_module, "FormationEnv", Watched)
    # excitation strong enough that the actors' commands plus it always pass the clamp: the config check refuses it
    # (above 0.12 here), so it is set past the check; the clamp must hold whatever reaches it
    config = load_learn_config(learn_yaml(tmp_path, steps=100))
    config = replace(config, training=replace(config.training, excitation_amplitude=1.0))
    result = learn(config, tmp_path / "l", episodes=2)
    assert len(fleets) == 2 and [r.learned for r in result.records] == [0, 0]
    assert result.stopped == ("episodes 1-2 learned from no tick: the clamp (v_max 0.4 m/s, w_max 0.4 rad/s) cut a "
                              "command of every one; nothing would be learned")
    vel = [abs(c.int_arg()) for fleet in fleets for robot in fleet.robots.values()
           for _, c in robot.firmware.commands(Command.VEL)]
    rvel = [abs(c.int_arg()) for fleet in fleets for robot in fleet.robots.values()
            for _, c in robot.firmware.commands(Command.RVEL)]
    assert len(vel) >= 4 * 100 * 0.9 and len(rvel) == len(vel)
    assert max(vel) <= V_CAP_MM_S and max(rvel) <= W_CAP_DEG_S
    assert max(rvel) == W_CAP_DEG_S  # the clamp did bite


def test_weights_that_blow_up_stop_learning_keep_the_last_good_ones_and_exit_1(tmp_path, capsys, monkeypatch):
    """The robots are not the model: rates the model check passed may still blow the weights up on them. Here the
    check is taken out (it refuses these rates, test_bad_input_is_one_line_and_exit_2) to reach the net behind it."""
    monkeypatch.setattr(learn_config_module, "check_rates", lambda training: None)
    path = learn_yaml(tmp_path, actor_rate=1e6, critic_rate=1e6)
    code, _out, err = cli(capsys, path, "--fast", "--episodes", 3, "--steps", 60, "--out", tmp_path / "l")
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("p3dx-hil learn: learning stopped: ") and "last good weights" in lines[0]
    summary = json.loads((tmp_path / "l" / "summary.json").read_text())
    assert summary["stopped"] in lines[0] and summary["episodes"] == 1
    initial = np.tile(make_basis("isotropic3").lift(np.array([1.5, 1.0, 1.0])), (2, 2))
    assert np.array_equal(learned_weights(tmp_path / "l"), initial)  # stopped in the first episode: the initial ones
    state = json.loads((tmp_path / "l" / "state.json").read_text())
    assert np.array_equal(np.array(state["weights"]), initial)  # --resume would go on from the good ones
    assert summary["k_q"] == pytest.approx(0.5) and summary["k_p"] == pytest.approx(1.0)
    assert np.isfinite(summary["cost_over_lqr"])


KEYS = ("actor_pull, actor_rate, basis, benchmark, collision_distance, critic_rate, dt, episodes, excitation_amplitude, "
        "excitation_frequencies, initial_weights, q_weight, r_neighbour, r_self, rate_decay, scenario, seed, "
        "start_heading, start_speed, start_spread, steps, stop_tolerance, stop_window, weighting")


@pytest.mark.parametrize("case, learning, top, message", [
    ("a wrong key", {"actor_rat": 0.5}, None, f"learning.actor_rat: found 0.5, allowed known keys only: {KEYS}"),
    ("arena min > max", {"arena": [6.0, -5.0, -4.0, 4.0]}, None,
     "learning.arena: found [6.0, -5.0, -4.0, 4.0], allowed [x_min, y_min, x_max, y_max] with x_min < x_max, "
     "y_min < y_max"),
    ("a scenario of the wrong size", {"scenario": "four_robot_sim"}, None,
     "learning.scenario: found 'four_robot_sim', allowed a scenario of 2 robots, as the config's robots (this one has 4)"),
    ("a real port with --fast", {}, {"robots": [{"name": "r0", "port": "tcp://127.0.0.1:9", "offset": [0, 0],
                                                 "start_pose": [0, 0, 0], "pinned": True},
                                                {"name": "r1", "port": "embedded", "offset": [0, -1],
                                                 "start_pose": [-1, -1.5, 0]}]},
     "robots: found 'r0 on tcp://127.0.0.1:9', allowed only embedded robots with --fast (real robots and simulators "
     "run in real time)"),
    ("an excitation the clamp would cut most ticks", {"excitation_amplitude": 1e9}, None,
     "learning.excitation_amplitude: found 1000000000.0, allowed at most 0.1197 m/s^2 per sinusoid: more moves a "
     "controlled point, through the initial policy, faster (RMS) than the clamp's 0.12 m/s (w_max x look_ahead, "
     "sideways), so the clamp would cut most ticks and a cut tick is not learned from"),
    ("rates that diverge on the model", {"actor_rate": 1e6, "critic_rate": 1e6}, None,
     "learning.critic_rate: found 1000000.0, allowed rates the update does not diverge with on two_robot_1m's error "
     "model (trained there at critic_rate 1e+06, actor_rate 1e+06, actor_pull 1, the weights went non-finite in "
     "episode 1)"),
    ("an actor rate past the pull's overshoot", {"actor_rate": 21.0}, None,
     "learning.actor_rate: found 21.0, allowed rates the update does not diverge with on two_robot_1m's error model "
     "(trained there at critic_rate 2, actor_rate 21, actor_pull 1, the weights went non-finite in episode 1)"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, case, learning, top, message):
    path = learn_yaml(tmp_path, top=top, **learning)
    code, _out, err = cli(capsys, path, "--fast", "--episodes", 1, "--steps", 10, "--out", tmp_path / "l")
    assert code == 2, case
    assert err.splitlines() == [f"p3dx-hil learn: error: {path}: {message}"], case
    assert not (tmp_path / "l").exists()


def test_the_excitation_limit_admits_the_shipped_configs_and_scales_with_the_clamp(tmp_path):
    """0.1197 m/s^2 on learn_two_robot (w_max 0.4 rad/s x look_ahead 0.3 m = 0.12 m/s sideways): its 0.1 passes;
    learn_four_robot's look_ahead of 1 m makes the clamp's sideways speed 0.4 m/s, as v_max, so its limit is 0.4/0.12
    times as high."""
    two, four = load_learn_config(TWO), load_learn_config(FOUR)
    limit_two, speed_two, _ = excitation_limit(two.training, two.run)
    limit_four, speed_four, _ = excitation_limit(four.training, four.run)
    assert (speed_two, speed_four) == (pytest.approx(0.12), pytest.approx(0.4))
    assert two.training.excitation_amplitude < limit_two == pytest.approx(0.1197, abs=1e-4)
    assert four.training.excitation_amplitude < limit_four == pytest.approx(limit_two * 0.4 / 0.12)
    assert load_learn_config(learn_yaml(tmp_path, excitation_amplitude=0.119)).training.excitation_amplitude == 0.119


def session(tmp_path: Path, name: str, *argv) -> Path:
    """A learning folder of a short session (lock-step), to start another one on."""
    out = tmp_path / name
    assert main(["learn", str(TWO), "--fast", "--episodes", "1", "--steps", "10", "--out", str(out), *map(str, argv)]) == 0
    return out


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("case", ["--from another team's actor", "--out a file", "--out another session",
                                  "--out a stopped session's folder", "--out a folder of other files",
                                  "--resume another team's session"])
def test_a_bad_folder_or_actor_is_one_line_and_exit_2_and_no_session_is_touched(tmp_path, capsys, case):
    """A session is never written over nor mixed with another (episodes.csv reading 1, 2, 1, 2, the old episode
    folders set aside as if interrupted); an actor or a folder of another team is refused before anything is."""
    args: tuple = ()
    if case == "--from another team's actor":
        out, args = tmp_path / "l", ("--from", "four_robot_sim", "--out", tmp_path / "l")
        message = (f"--from: found 'four_robot_sim', allowed an actor for the 2 robots of {TWO} "
                   "(its scenario four_robot_sim has 4)")
    elif case == "--out a file":
        out = tmp_path / "file"
        out.write_text("mine\n")
        args, message = ("--out", out), f"--out: found '{out}', allowed a folder for the learning session, not a file"
    elif case == "--out another session":
        out = session(tmp_path, "old")
        args = ("--out", out)
        message = (f"--out: found '{out}', allowed a new or empty folder: it holds a learning session (go on with "
                   f"--resume {out}, or choose another --out)")
    elif case == "--out a stopped session's folder":  # stopped before its first episode was kept: no state.json
        out = session(tmp_path, "old")
        for name in ("state.json", "episodes.csv", "learning.mcap", "learned.npz", "learned.json", "learning.png"):
            (out / name).unlink()
        args, message = ("--out", out), (f"--out: found '{out}', allowed a new or empty folder: it holds a stopped "
                                         "session's config.json, summary.json, episodes")
    elif case == "--out a folder of other files":
        out = tmp_path / "mine"
        out.mkdir()
        for name in ("a.txt", "b.txt", "c.txt", "d.txt"):
            (out / name).write_text(name)
        args = ("--out", out)
        message = f"--out: found '{out}', allowed a new or empty folder: it holds other files (a.txt, b.txt, c.txt, ...)"
    else:
        out = tmp_path / "four"
        out.mkdir()
        (out / "state.json").write_text(json.dumps({"weights": np.zeros((4, 6)).tolist(), "records": []}))
        args = ("--resume", out)
        message = (f"--resume: found '{out}', allowed a learning folder of the 2 robots of {TWO} "
                   "(its state.json holds 4 agents' weights)")
    before = snapshot(out) if out.is_dir() else None
    code, _out, err = cli(capsys, TWO, "--fast", "--episodes", 2, "--steps", 10, *args)
    assert code == 2 and err.splitlines() == [f"p3dx-hil learn: error: {message}"], case
    if before is None:
        assert not out.exists() or out.read_text() == "mine\n"
    else:
        assert snapshot(out) == before  # not a byte of it changed


def test_episodes_that_learn_from_no_tick_end_the_session_with_the_reason_and_exit_1(tmp_path, capsys):
    """A clamp of 1 cm/s cuts every command: three such episodes in a row end the session (one may be bad luck),
    as a failed check does: one line, exit 1, the records of the episodes run kept."""
    path = learn_yaml(tmp_path, excitation_amplitude=0.0, top={"limits": {"v_max": 0.01, "w_max": 0.4}})
    code, out, err = cli(capsys, path, "--fast", "--episodes", 5, "--steps", 20, "--out", tmp_path / "l")
    reason = ("episodes 1-3 learned from no tick: the clamp (v_max 0.01 m/s, w_max 0.4 rad/s) cut a command of every "
              "one; nothing would be learned")
    assert code == 1 and err.splitlines() == [f"p3dx-hil learn: learning stopped: {reason}"]
    assert "episode 3/5" in out and "episode 4/5" not in out
    summary = json.loads((tmp_path / "l" / "summary.json").read_text())
    assert summary["stopped"] == reason and summary["episodes"] == 3
    assert [int(r["learned"]) for r in csv.DictReader((tmp_path / "l" / "episodes.csv").open())] == [0, 0, 0]


KILL = """
import os, sys
from pathlib import Path
replace, committed = os.replace, [0]
def dying(src, dst):  # the process dies (as by SIGKILL: no finally, no handler) at one instant of writing records
    name = Path(dst).name
    if name == {target!r} and committed[0] == 2:
        os._exit(137)
    replace(src, dst)
    if name == "state.json":
        committed[0] += 1
        if {after!r} and committed[0] == 3:
            os._exit(137)
os.replace = dying
from p3dx_hil.cli import main
sys.exit(main(sys.argv[1:]))
"""


def episodes_of(folder: Path) -> dict[str, list[int]]:
    """The episode numbers each record of a learning folder holds."""
    with (folder / "learning.mcap").open("rb") as f:
        mcap = [json.loads(m.data)["episode"] for _, _, m in make_reader(f).iter_messages(topics=["/learning/episode"])]
    return {"episodes.csv": [int(r["episode"]) for r in csv.DictReader((folder / "episodes.csv").open())],
            "learning.mcap": mcap,
            "state.json": [r["episode"] for r in json.loads((folder / "state.json").read_text())["records"]]}


@pytest.mark.parametrize("instant", ["before episodes.csv", "before learning.mcap", "before state.json",
                                     "after state.json"])
def test_a_kill_while_the_records_are_written_leaves_them_agreeing_once_resumed(tmp_path, capsys, instant):
    """state.json is the commit point: a kill between writing episode 3's records leaves it at episode 2 (or 3 once
    in), the others whole and at most one ahead; --resume rewrites them from it and goes on, so every record holds
    episodes 1..5 once each, as a session never killed writes them."""
    where, target = instant.split()
    common = ("--fast", "--steps", 30)
    code = KILL.format(target=target if where == "before" else "", after=where == "after")
    killed = tmp_path / "killed"
    proc = subprocess.run([sys.executable, "-c", code, "learn", str(TWO), *map(str, common), "--episodes", "5",
                           "--out", str(killed)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 137, proc.stderr
    kept = 3 if where == "after" else 2
    assert episodes_of(killed)["state.json"] == list(range(1, kept + 1))
    assert cli(capsys, TWO, *common, "--episodes", 5, "--resume", killed)[0] == 0
    assert episodes_of(killed) == {key: [1, 2, 3, 4, 5] for key in ("episodes.csv", "learning.mcap", "state.json")}
    assert json.loads((killed / "summary.json").read_text())["episodes"] == 5
    straight = tmp_path / "straight"
    assert cli(capsys, TWO, *common, "--episodes", 5, "--out", straight)[0] == 0
    assert (killed / "episodes.csv").read_text() == (straight / "episodes.csv").read_text()
    assert np.array_equal(learned_weights(killed), learned_weights(straight))


# -- acceptance, on the configs' budgets ----------------------------------------------------------------------


def trained_cost_over_lqr(tmp_path: Path, config: str, graph: str = "formation") -> float:
    """What `p3dx-hil train` reaches on the model for the same scenario and update (its whole budget)."""
    if not (tmp_path / "trained" / "t.json").exists():
        assert main(["train", str(CONFIGS / config), "--out", str(tmp_path / "trained"), "--name", "t", "--no-plot"]) == 0
    return json.loads((tmp_path / "trained" / "t.json").read_text())["cost_ratios"][f"{graph}_continuous_to_lqr"]


def deployed_spacing(tmp_path: Path, actor: Path | str, name: str, steps: int | None = 500, base: Path = TWO) -> dict:
    """`p3dx-hil run --fast` of the learn config's robots with `actor`: the spacing after the settle step."""
    path = deploy_config(tmp_path, actor, name, steps, base)
    assert main(["run", str(path), "--fast", "--no-plot", "--out", str(tmp_path / name)]) == 0
    summary = json.loads((tmp_path / name / "summary.json").read_text())
    return summary["separation_error"][f"after_step_{load_run_config(str(path)).settle_step}"]


@pytest.mark.timeout(900)
def test_two_robots_learn_to_train_s_cost_and_the_learned_actor_keeps_the_spacing(tmp_path, capsys):
    """The config's budget: 200 episodes or the recipe's stop rule, which ends it some 35 episodes in."""
    code, _out, err = cli(capsys, TWO, "--fast", "--out", tmp_path / "l")
    assert code == 0, err
    summary = json.loads((tmp_path / "l" / "summary.json").read_text())
    assert summary["settled"] and 20 <= summary["episodes"] < 200
    trained = trained_cost_over_lqr(tmp_path, "train/two_robot_1m.yaml")
    print(f"learned cost/LQR {summary['cost_over_lqr']:.4f}, train's {trained:.4f}")
    assert abs(summary["cost_over_lqr"] - trained) <= 0.02
    spacing = deployed_spacing(tmp_path, tmp_path / "l" / "learned.npz", "deployed")
    print(f"deployed: after the settle step max {spacing['max_m'] * 100:.2f} cm, RMS {spacing['rms_m'] * 100:.2f} cm")
    assert spacing["max_m"] <= 0.03 and spacing["rms_m"] <= 0.015


@pytest.mark.slow  # 20 s; two robots learn to train's cost in the default suite
@pytest.mark.timeout(900)
def test_four_robots_learn_to_train_s_cost_on_both_graphs_and_the_learned_actor_keeps_the_square(tmp_path, capsys):
    """Section V on embedded robots: the cost over LQR on the formation's complete graph and on the starts'
    star graph within 0.02 of train's, and the learned actor deployed keeps every spacing of the square."""
    code, _out, err = cli(capsys, FOUR, "--fast", "--out", tmp_path / "l")
    assert code == 0, err
    summary = json.loads((tmp_path / "l" / "summary.json").read_text())
    assert summary["settled"] and 20 <= summary["episodes"] < 200
    for graph, key in (("formation", "cost_over_lqr"), ("start", "cost_over_lqr_start")):
        trained = trained_cost_over_lqr(tmp_path, "train/four_robot.yaml", graph)
        print(f"{graph} graph: learned cost/LQR {summary[key]:.4f}, train's {trained:.4f}")
        assert abs(summary[key] - trained) <= 0.02
    spacing = deployed_spacing(tmp_path, tmp_path / "l" / "learned.npz", "deployed", None, FOUR)
    print(f"deployed: after the settle step max {spacing['max_m'] * 100:.2f} cm, RMS {spacing['rms_m'] * 100:.2f} cm")
    assert spacing["max_m"] <= 0.03 and spacing["rms_m"] <= 0.015


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_eight_robots_in_a_wedge_learn_to_train_s_cost_and_the_learned_actor_holds_the_wedge(tmp_path, capsys):
    """A team given by its shape (configs/learn/wedge_8.yaml, ~1 min): within 0.02 of train's cost over LQR
    (measured +0.0098, 29 episodes), and the learned actor deployed holds every spacing of the wedge."""
    wedge = CONFIGS / "learn" / "wedge_8.yaml"
    code, _out, err = cli(capsys, wedge, "--fast", "--out", tmp_path / "l")
    assert code == 0, err
    summary = json.loads((tmp_path / "l" / "summary.json").read_text())
    assert summary["settled"] and summary["episodes"] < 200
    trained = trained_cost_over_lqr(tmp_path, "train/wedge_8.yaml")
    print(f"learned cost/LQR {summary['cost_over_lqr']:.4f}, train's {trained:.4f}")
    assert abs(summary["cost_over_lqr"] - trained) <= 0.02
    spacing = deployed_spacing(tmp_path, tmp_path / "l" / "learned.npz", "deployed", None, wedge)
    print(f"deployed: after the settle step max {spacing['max_m'] * 100:.2f} cm, RMS {spacing['rms_m'] * 100:.2f} cm")
    assert spacing["max_m"] <= 0.03 and spacing["rms_m"] <= 0.015


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_fine_tuning_the_shipped_actor_on_amrisim_s_lag_keeps_the_spacing_and_is_no_worse(tmp_path, capsys):
    """Fine-tuning probes gently: the probing itself moves the robots off their places (at configs/learn/two_robot.yaml's
    0.1 m/s^2 per sinusoid the spacing after step 200 is 5-9 cm RMS; at 0.02 up to 4 cm max; at 0.01 up to
    2.6 cm max, 1.4 cm RMS, measured on 4 episodes), so this one probes at 0.005."""
    path = learn_yaml(tmp_path, excitation_amplitude=0.005)
    assert yaml.safe_load(path.read_text())["emulator"]["response"] == "amrisim"
    code, _, err = cli(capsys, path, "--fast", "--episodes", 10, "--from", "two_robot_1m", "--out", tmp_path / "l")
    assert code == 0, err
    episodes = sorted((tmp_path / "l" / "episodes").iterdir())
    assert len(episodes) == 10
    for episode in episodes:
        summary = json.loads((episode / "summary.json").read_text())
        after = summary["separation_error"]["after_step_200"]
        print(f"{episode.name}: after step 200 max {after['max_m'] * 100:.2f} cm, RMS {after['rms_m'] * 100:.2f} cm")
        assert summary["stop_reason"] == "completed", episode.name
        assert after["max_m"] <= 0.03 and after["rms_m"] <= 0.015, episode.name
    tuned_gains, shipped_gains = load_pretrained(tmp_path / "l" / "learned.npz").gains, load_pretrained("two_robot_1m").gains
    print(f"gains (k_q, k_p): fine-tuned {tuned_gains}, shipped {shipped_gains}")
    assert max(abs(a - b) for a, b in zip(tuned_gains, shipped_gains, strict=True)) > 1e-3  # it did learn
    tuned = deployed_spacing(tmp_path, tmp_path / "l" / "learned.npz", "tuned")
    shipped = deployed_spacing(tmp_path, "two_robot_1m", "shipped")
    print(f"deployed after the settle step: fine-tuned max {tuned['max_m'] * 100:.2f} cm RMS {tuned['rms_m'] * 100:.2f} cm; "
          f"shipped max {shipped['max_m'] * 100:.2f} cm RMS {shipped['rms_m'] * 100:.2f} cm")
    assert tuned["max_m"] <= 0.03 and tuned["rms_m"] <= 0.015
    assert tuned["rms_m"] <= shipped["rms_m"] + 1e-3 and tuned["max_m"] <= shipped["max_m"] + 1e-3  # within 1 mm


def test_one_laptop_agents_a_tick_apart_hold_the_same_weights_and_measure_no_disagreement():
    """Two agents of one team, one hearing the other a tick late: each forms the team's update of a tick once
    both have said it, and the episode's last ones from the other's last messages, so they end with the same
    weights; each message says which tick's update its weights are after, and the agreement is measured after
    the same update (not assumed the tick before the message's)."""
    training = load_learn_config(TWO).training
    learners = [learner_module.ConsensusLearner(training) for _ in range(2)]
    for learner in learners:
        learner.begin(0, training.seed)
    rng = np.random.default_rng(3)
    said: dict[int, list] = {0: [], 1: []}
    adjacency, pinning = np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([1.0, 0.0])
    for tick in range(1, 31):
        errors, a0 = 0.5 * rng.normal(size=(2, 4)), 0.01 * rng.normal(size=(2, 2))
        for own, learner in enumerate(learners):
            other = 1 - own
            heard = said[other][: tick - 1] if own == 0 else said[other][: max(tick - 2, 0)]  # agent 1 a tick late
            _, u_pi = learner.step_agent(own, errors, adjacency, pinning, a0, 0.1 * tick, {other: heard}, tick)
            said[own].append(learner_module.Heard(errors[own], u_pi, learner.weights[own].copy(), tick,
                                                  updated=learner.updated_through))
            learner.commanded(tick, False)
    assert learners[0].updated_through == 29 and learners[1].updated_through == 28  # one a tick behind
    assert learners[0].disagreement() == learners[1].disagreement() == 0.0
    for own, learner in enumerate(learners):  # the episode's end: each has the other's last messages
        learner.finish_episode(own, {1 - own: said[1 - own]}, pinning)
    assert learners[0].updated_through == learners[1].updated_through == 30
    assert np.array_equal(learners[0].weights, learners[1].weights)
    assert np.abs(learners[0].weights - learners[0].good).max() > 1e-4  # they learned


def test_a_tick_whose_commands_the_clamp_cut_is_not_learned_from(tmp_path):
    """The critic's regressor assumes the robots move as the error model does: not while the clamp holds a
    command back. With a clamp of 1 cm/s every tick's command is cut: nothing is learned, nothing moves the
    weights; with the usual clamp, most ticks are learned from once the formation has formed."""
    tight = load_learn_config(learn_yaml(tmp_path, name="tight.yaml", steps=60, excitation_amplitude=0.0,
                                         top={"limits": {"v_max": 0.01, "w_max": 0.4}}))
    held = learn(tight, tmp_path / "tight", episodes=1)
    initial = np.tile(make_basis("isotropic3").lift(np.array(tight.training.initial_weights)), (2, 2))
    assert held.records[0].learned == 0 and np.array_equal(np.array(held.records[0].weights), initial)
    free = learn(load_learn_config(learn_yaml(tmp_path, steps=150)), tmp_path / "free", episodes=1)
    assert 0 < free.records[0].learned < 150 and not np.array_equal(np.array(free.records[0].weights), initial)


def test_learn_without_the_rl_extra_is_one_line_naming_it(tmp_path):
    """pettingzoo and gymnasium are the `rl` extra, not the core package's: their absence is one line, exit 2."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['pettingzoo'] = None; from p3dx_hil.cli import main; "
            f"sys.exit(main(['learn', {str(TWO)!r}, '--fast', '--out', {str(tmp_path / 'l')!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "p3dx-hil learn: error: FormationEnv and learn need pettingzoo and gymnasium: pip install -e '.[rl]'"]
    assert not (tmp_path / "l").exists()


def test_episode_ends_are_counted_by_their_kind_and_old_records_by_their_words() -> None:
    from controllers.experience import EpisodeRecord
    from p3dx_hil.learning.records import ended_counts

    def record(ended: str, kind: str) -> EpisodeRecord:
        return EpisodeRecord(1, 10, ended, 1.0, 1.0, 1.0, 1.0, 0.0, ended_kind=kind)

    records = [
        record("completed", "completed"),
        record("r0 and r1 0.7 m apart closing at 0.3 m/s: would come closer than the safety distance", "safety distance"),
        record("r1's agent stopped: r0 and r1 0.7 m apart: would come closer than the safety distance", "safety distance"),
        record("r1's agent stopped: link fault on r1: port closed", "agent stopped"),  # a peer's stop for good
        record("r2 left the arena (4.1, 0.2)", "arena"),
        record("interrupted (SIGTERM)", "other"),  # no kind the core names: its first words
        record("stale link on r1: no good SIP in time", ""),  # resumed from a state of before kinds were kept
        record("r2 left the arena (4.1, 0.2)", ""),
    ]
    assert ended_counts(records) == {"agent stopped": 1, "arena": 2, "completed": 1, "interrupted (SIGTERM)": 1,
                                     "safety distance": 2, "stale link": 1}
