"""Each robot's command on its own SIP (`cycle: sip`) against every command on the loop's timer (`cycle: timer`),
in lock-step on embedded robots whose SIPs are half a cycle apart."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from drivers.clock import SimClock, WallClock
from drivers.robot import P3dx
from drivers.sip import Command
from p3dx_hil.compose.runner import open_experiment, run_experiment
from p3dx_hil.config.run import default_config, load_run_config
from p3dx_hil.core.schedule import OnEachSip, oldest_fresh

ROOT = Path(__file__).resolve().parents[1]

STEPS = 60
DELAY = 0.05  # s r1 opens its session after r0


@pytest.fixture
def staggered(monkeypatch):
    """r1 opens its session DELAY s after r0, so its SIP slots fall in between r0's (`phase`)."""
    connect = P3dx.connect

    def later(self):
        if self.name == "r1":
            self._clock.sleep(DELAY)
        return connect(self)

    monkeypatch.setattr(P3dx, "connect", later)


def run(tmp_path, cycle):
    config = replace(default_config(), steps=STEPS, cycle=cycle)
    result, fleet = run_experiment(config, clock=SimClock(), run_dir=tmp_path / cycle)
    with open(tmp_path / cycle / "ticks.csv") as f:
        rows = list(csv.DictReader(f))
    return result, fleet, rows


def phase(fleet) -> float:
    """s from each of r0's SIPs to r1's next."""
    r0, r1 = (np.array(fleet.robots[n].firmware.sip_sent)[-10:] for n in ("r0", "r1"))
    return float(np.median((r1 - r0) % 0.1))


def ages(rows, robot):
    return np.array([float(r[f"{robot}.pose_age_s"]) for r in rows[1:]])  # the first tick may precede a command


def test_on_sip_every_command_comes_from_a_pose_of_that_instant(tmp_path, staggered):
    result, fleet, rows = run(tmp_path, "sip")
    assert result.completed and len(rows) == STEPS  # one row a tick, as on the timer
    assert [float(r["t"]) for r in rows] == pytest.approx(np.arange(STEPS) * 0.1)
    for robot in ("r0", "r1"):
        assert np.all(np.abs(ages(rows, robot)) < 1e-6), robot
    for r in rows:  # a row's true separation is its robots' true poses', all as sensed at the tick's start
        apart = np.hypot(float(r["r0.true_x"]) - float(r["r1.true_x"]), float(r["r0.true_y"]) - float(r["r1.true_y"]))
        assert float(r["true_separation"]) == pytest.approx(apart, abs=1e-9)
    # each VEL left at the instant of one of that robot's SIPs, one a tick: the robots' commands as far apart
    between = phase(fleet)
    assert 0.01 < between < 0.09  # the robots' SIPs are apart: the test is not trivially met
    sent = {}
    for name, robot in fleet.robots.items():
        sips = np.array(robot.firmware.sip_sent)
        vel = np.array([t for t, c in robot.firmware.commands(Command.VEL) if c.arg])
        nearest = np.abs(vel[:, None] - sips[None, :]).min(axis=1)
        assert len(vel) >= STEPS - 2 and np.all(nearest < 1e-6), name
        sent[name] = vel
    assert np.median((sent["r1"][:40] - sent["r0"][:40]) % 0.1) == pytest.approx(between, abs=1e-6)


def test_on_the_timer_one_robots_pose_is_half_a_cycle_old(tmp_path, staggered):
    """What `cycle: sip` removes: with one decision a tick, right after one robot's SIP, the other's pose is
    as old as its SIP came earlier in the cycle."""
    result, fleet, rows = run(tmp_path, "timer")
    assert result.completed
    between = phase(fleet)
    old = sorted(float(np.median(ages(rows, robot))) for robot in ("r0", "r1"))
    assert old[0] < 1e-6
    assert min(abs(old[1] - between), abs(old[1] - (0.1 - between))) < 1e-6 and old[1] > 0.01


def test_both_cycles_keep_the_formation_alike(tmp_path, staggered):
    _, _, on_sip = run(tmp_path, "sip")
    _, _, on_timer = run(tmp_path, "timer")
    for rows in (on_sip, on_timer):
        assert float(rows[-1]["r0.x"]) > 0.5  # the robots drove
    a = np.array([float(r["separation"]) for r in on_sip])
    b = np.array([float(r["separation"]) for r in on_timer])
    assert np.max(np.abs(a - b)) < 0.05  # the same run, not another: the spacing within 5 cm tick by tick


def test_the_turn_goes_to_the_robot_whose_sip_has_waited_longest(tmp_path):
    """Several robots' SIPs waiting at once (they came during other turns): the oldest SIP's robot is served
    first, whatever the config's order, and each once."""
    config = replace(load_run_config(ROOT / "configs" / "run" / "four_robot_sim.yaml"), steps=5)
    clock = SimClock()
    with open_experiment(config, clock=clock, run_dir=tmp_path / "run") as (experiment, _fleet):
        experiment.start()
        robots = {r.name: r for r in experiment.robots}
        clock.sleep(0.1)  # a new SIP from each robot is there, none taken yet
        arrival = ["r3", "r1", "r0", "r2"]
        for name in arrival:  # taken (and stamped) one after the other
            robots[name].read()
            clock.sleep(0.001)
        assert all(r.fresh for r in robots.values())
        served = []
        while (robot := oldest_fresh(experiment.robots)) is not None:
            served.append(robot.name)
            robot.command(0.0, 0.0, clock.now())
        assert served == arrival


def test_in_real_time_every_turn_is_the_oldest_waiting_sips(tmp_path, monkeypatch):
    """Over TCP with reader threads: whenever a turn starts, no robot waiting for its turn has an older SIP; and
    the turns leave the filters alone (a filter is carried only to the tick's end and the next one's start, not to
    every other robot's turn: its estimate does not depend on how many robots there are)."""
    turn = OnEachSip._turn
    seen: list[tuple[float, list[float]]] = []

    def watched(loop, robot, k, now):
        seen.append((robot.sip_stamp, [r.sip_stamp for r in loop.robots if r.fresh]))
        return turn(loop, robot, k, now)

    monkeypatch.setattr(OnEachSip, "_turn", staticmethod(watched))
    config = replace(load_run_config(ROOT / "configs" / "run" / "four_robot_sim.yaml"), steps=15, cycle="sip")
    result, _ = run_experiment(config, clock=WallClock(), run_dir=tmp_path / "run")
    assert result.completed and len(seen) >= 4 * 14
    assert all(stamp == min(waiting) for stamp, waiting in seen)
    with open(tmp_path / "run" / "ticks.csv") as f:
        rows = list(csv.DictReader(f))
    for row in rows[1:]:
        for name in ("r0", "r1", "r2", "r3"):
            steps = row[f"{name}.filter_steps"].split()
            assert sum("@" not in s for s in steps) <= 2, (name, steps)  # predictions: the tick's end, the next start


def test_in_real_time_the_dead_times_are_identified_between_the_sips_not_at_the_tick_start(tmp_path, monkeypatch):
    """Each robot's dead time is still identified, on its ticks, but outside `sense` (the tick's start, which
    the SIPs just after it wait for): in the gaps the turns leave."""
    from controllers.latency import DeadTimeEstimator
    from p3dx_hil.core.loop import Experiment

    calls: list[tuple[int, bool]] = []
    update, sense = DeadTimeEstimator.update, Experiment.sense
    in_sense = [False]

    def counted(self, log):
        calls.append((id(self), in_sense[0]))
        return update(self, log)

    def sensing(self):
        in_sense[0] = True
        try:
            return sense(self)
        finally:
            in_sense[0] = False

    monkeypatch.setattr(DeadTimeEstimator, "update", counted)
    monkeypatch.setattr(Experiment, "sense", sensing)
    config = replace(load_run_config(ROOT / "configs" / "run" / "four_robot_sim.yaml"), steps=25, cycle="sip")
    result, _ = run_experiment(config, clock=WallClock(), run_dir=tmp_path / "run")
    assert result.completed
    assert len({estimator for estimator, _ in calls}) == 4 and len(calls) >= 8  # every robot, every ten ticks
    assert not any(during for _, during in calls)


def test_in_real_time_the_ticks_own_controller_step_is_formed_in_a_gap_not_at_the_tick_start(tmp_path, monkeypatch):
    """`sense` leaves the tick's controller step (its record's |e_i|; each turn forms its own) unformed; a gap
    between the turns forms it, and the record has every robot's |e_i| from it."""
    from p3dx_hil.core.loop import Experiment

    sense, between = Experiment.sense, Experiment.work_between
    at_sense: list[bool] = []
    in_gap: list[int] = []

    def sensing(self):
        sensed = sense(self)
        at_sense.append(sensed.formed)
        return sensed

    def gap(self, sensed, room):
        before = sensed.formed
        between(self, sensed, room)
        if sensed.formed and not before:
            in_gap.append(sensed.step)

    monkeypatch.setattr(Experiment, "sense", sensing)
    monkeypatch.setattr(Experiment, "work_between", gap)
    config = replace(load_run_config(ROOT / "configs" / "run" / "four_robot_sim.yaml"), steps=15, cycle="sip")
    result, _ = run_experiment(config, clock=WallClock(), run_dir=tmp_path / "run")
    assert result.completed and len(at_sense) == 15 and not any(at_sense)
    assert len(in_gap) >= 12 and len(set(in_gap)) == len(in_gap)  # four robots leave gaps of ~25 ms: most ticks
    with open(tmp_path / "run" / "ticks.csv") as f:
        rows = list(csv.DictReader(f))
    norms = [float(row[f"{name}.e_norm"]) for row in rows for name in ("r0", "r1", "r2", "r3")]
    assert all(np.isfinite(norms)) and max(norms) > 0.0
