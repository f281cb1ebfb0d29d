"""The run loop end to end over emulated robots, and every safety invariant caused on purpose.

Runs are lock-step (`SimClock`, in-process emulator links) unless a test needs real processes; the
emulator's own command log is the witness of what each robot received and when.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controllers.deployment import ControlStep
from drivers.clock import SimClock
from drivers.sip import Command
from mock_robot.faults import Faults
from mock_robot.firmware import State
from mock_robot.response import RESPONSE_PROFILES
from p3dx_hil.compose.runner import run_experiment
from p3dx_hil.config.run import RobotEntry, default_config, load_run_config
from p3dx_hil.core.listener import Listener
from p3dx_hil.record.mcap_log import iter_mcap_messages
from wire import odometry_world_pose

CYCLE = 0.1


def two_robots(**changes):
    """The default config; dead time fixed at 0, so a scripted controller is asked for the run time itself
    (with a dead time it is asked for the time its command will act)."""
    config = default_config(None)
    return replace(config, **{"dead_time": 0.0, **changes})


class Scripted:
    """A stand-in controller: `fn(t, poses)` gives (v, omega) arrays."""

    def __init__(self, fn):
        self.fn = fn

    def step(self, t, poses, velocities):
        v, w = self.fn(t, poses)
        return ControlStep(np.asarray(v, float), np.asarray(w, float))


DRIVE = Scripted(lambda t, p: ([0.2, 0.2], [0.0, 0.0]))


def assert_stopped_within_one_cycle(fleet, t_stop):
    """Every robot received VEL 0, RVEL 0, then ENABLE 0, then CLOSE, no later than one cycle after t_stop."""
    for name, robot in fleet.robots.items():
        fw = robot.firmware
        close = fw.commands(Command.CLOSE, since=t_stop - 1e-9)
        assert close, f"{name} got no CLOSE"
        t_close = close[0][0]
        assert t_close <= t_stop + CYCLE + 1e-9, f"{name}: CLOSE at {t_close}, stop at {t_stop}"
        enable0 = [t for t, c in fw.commands(Command.ENABLE, since=t_stop - 1e-9) if c.arg == 0]
        vel0 = [t for t, c in fw.commands(Command.VEL, since=t_stop - 1e-9) if c.arg == 0]
        rvel0 = [t for t, c in fw.commands(Command.RVEL, since=t_stop - 1e-9) if c.arg == 0]
        assert vel0 and rvel0 and enable0, name
        assert vel0[0] <= enable0[0] <= t_close and rvel0[0] <= enable0[0]
        # latched: nothing but zero motion after the stop (in the order the robot got them: at the stop's instant
        # another robot's command, checked before the cause showed, may still have gone out just before it)
        after = fw.commands(since=t_stop - 1e-9)
        first_stop = next(i for i, (_, c) in enumerate(after) if c.command in (Command.VEL, Command.STOP) and not c.arg)
        moving = [c for _, c in after[first_stop:] if c.command in (Command.VEL, Command.RVEL) and c.arg]
        assert not moving, f"{name} was sent motion after the stop: {moving}"


def assert_run_folder_complete(run_dir: Path, ticks: int, reason_part: str):
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["finished"] and reason_part in summary["stop_reason"]
    rows = (run_dir / "ticks.csv").read_text().strip().splitlines()
    assert len(rows) == ticks + 1  # header
    assert reason_part in (run_dir / "events.log").read_text()
    assert sum(1 for _ in iter_mcap_messages(run_dir / "run.mcap")) > ticks


@pytest.mark.parametrize("response, dead_time_ms", [("ideal", None), ("amrisim", None), ("amrisim", 300)])
def test_default_experiment_keeps_one_metre(tmp_path, response, dead_time_ms):
    """The paper's experiment, lock-step, on emulated robots with encoder noise, that answer at once, as
    AMRISim does (the default), and 300 ms later still: after step 200 the spacing error is within
    3 cm (1.5 cm RMS) and every heading within 10 deg of the path, the dead time found by itself."""
    config = default_config(None)
    assert config.emulator.encoder_noise_std > 0, "the shipped experiment runs with encoder noise"
    assert config.emulator.response == "amrisim" and config.dead_time is None, "the main job is the honest one"
    config = replace(config, emulator=replace(config.emulator, response=response, dead_time_ms=dead_time_ms))
    result, fleet = run_experiment(config, clock=SimClock(), run_dir=tmp_path)
    assert result.completed and result.steps == 500
    sep = result.summary["separation_error"]["after_step_200"]
    assert sep["rms_m"] <= 0.015 and sep["max_m"] <= 0.03
    assert result.summary["heading_from_path"]["after_step_200"]["max_deg"] <= 10.0
    profile = RESPONSE_PROFILES[response]
    lag = (profile.dead_time_ms if dead_time_ms is None else dead_time_ms) / 1000.0
    for link in result.summary["links"].values():  # identified: the lag, plus up to a SIP cycle of latching and phase
        assert lag - 0.03 <= link["dead_time_s"] <= lag + 0.15
    # the estimate follows the robots' own odometry closely, and the truth within the noise's drift
    odometry = [np.array(odometry_world_pose(r)[:2]) for r in fleet.robots.values()]
    truth = [np.array(r.true_world_pose()[:2]) for r in fleet.robots.values()]
    est = [np.array([r.x, r.y]) for r in result.last_tick.robots]
    for o, t, e in zip(odometry, truth, est, strict=True):
        assert np.linalg.norm(o - e) < 0.03
        assert np.linalg.norm(t - e) < 0.15  # dead reckoning over ~5 m with 2 % encoder noise
    assert abs(np.linalg.norm(truth[0] - truth[1]) - 1.0) < 0.1
    assert_stopped_within_one_cycle(fleet, result.halted_at)
    assert_run_folder_complete(tmp_path, 500, "completed")


@pytest.mark.parametrize("dead_time_ms", [0, 300])
def test_four_robots_hold_the_square_on_robots_that_answer_late(tmp_path, dead_time_ms):
    """The Section V scenario as shipped, on AMRISim-like robots with no dead time and with 300 ms: the
    converged square (after step 400) within 3 cm (1.5 cm RMS), headings within 10 deg of the path."""
    config = load_run_config(Path(__file__).resolve().parents[1] / "configs" / "run" / "four_robot_sim.yaml")
    config = replace(config, emulator=replace(config.emulator, dead_time_ms=dead_time_ms))
    result, _ = run_experiment(config, clock=SimClock(), run_dir=tmp_path)
    assert result.completed and config.settle_step == 400
    sep = result.summary["separation_error"]["after_step_400"]
    assert sep["rms_m"] <= 0.015 and sep["max_m"] <= 0.03
    assert result.summary["heading_from_path"]["after_step_400"]["max_deg"] <= 10.0


def test_robots_driven_together_are_stopped_before_they_meet(tmp_path):
    robots = (
        RobotEntry("a", "embedded", start_pose=(0.0, 0.0, 0.0), offset=(0.0, 0.0), pinned=True),
        RobotEntry("b", "embedded", start_pose=(1.5, 0.0, math.pi), offset=(0.0, -1.0)),
    )
    config = two_robots(robots=robots, steps=200)
    head_on = Scripted(lambda t, poses: ([0.3, 0.3], [0.0, 0.0]))
    result, fleet = run_experiment(config, clock=SimClock(), run_dir=tmp_path, controller=head_on)
    assert not result.completed and "closer than the safety distance" in result.stop_reason
    t_stop = result.halted_at
    assert_stopped_within_one_cycle(fleet, t_stop)
    # halted early enough that braking at the firmware's deceleration keeps them apart
    clock = fleet.robots["a"].firmware.clock
    clock.sleep(3.0)
    for robot in fleet.robots.values():
        robot.firmware.tick(clock.now())
        assert robot.firmware.velocity[0] == pytest.approx(0.0, abs=1e-6)
    a, b = (np.array(r.true_world_pose()[:2]) for r in fleet.robots.values())
    assert np.linalg.norm(a - b) >= config.safety_distance - 0.05
    assert_run_folder_complete(tmp_path, result.steps, "closer than the safety distance")


def test_a_nan_from_the_controller_stops_every_robot(tmp_path):
    def fn(t, poses):
        bad = math.nan if t >= 2.0 else 0.1
        return [0.1, bad], [0.0, 0.0]

    result, fleet = run_experiment(two_robots(steps=100), clock=SimClock(), run_dir=tmp_path, controller=Scripted(fn))
    assert "non-finite" in result.stop_reason and result.steps == 21
    assert_stopped_within_one_cycle(fleet, result.halted_at)
    assert_run_folder_complete(tmp_path, 21, "non-finite")


def test_an_exception_in_the_loop_stops_every_robot_and_keeps_the_records(tmp_path):
    def fn(t, poses):
        if t >= 1.0:
            raise RuntimeError("controller blew up")
        return [0.1, 0.1], [0.0, 0.0]

    holder = {}
    with pytest.raises(RuntimeError, match="blew up"):
        run_experiment(two_robots(steps=100), clock=SimClock(), run_dir=tmp_path, controller=Scripted(fn),
                       on_start=lambda exp: holder.update(exp=exp))
    exp = holder["exp"]
    assert exp.supervisor.halted and "RuntimeError" in exp.supervisor.reason
    for robot in exp.robots:
        assert robot.driver.health.state == "closed"
    assert_run_folder_complete(tmp_path, 10, "RuntimeError")


def test_a_stalled_sip_stream_stops_the_run_within_the_stale_time(tmp_path):
    faults = {"r1": Faults(sip_stall=(3.0, 100.0))}
    config = two_robots(steps=200)
    result, fleet = run_experiment(config, clock=SimClock(), run_dir=tmp_path, faults=faults,
                                   controller=Scripted(lambda t, p: ([0.1, 0.1], [0.0, 0.0])))
    assert "stale link on r1" in result.stop_reason
    t_stop = result.halted_at
    first_missing = 3.0 - fleet.robots["r1"].firmware.t0
    assert first_missing + config.stale_after - CYCLE <= t_stop <= first_missing + config.stale_after + 2 * CYCLE
    assert_stopped_within_one_cycle(fleet, t_stop)


def test_a_link_killed_mid_run_stops_the_others_and_the_watchdog_stops_it(tmp_path):
    faults = {"r0": Faults(disconnect_at=3.0)}
    holder = {}
    result, fleet = run_experiment(two_robots(steps=200), clock=SimClock(), run_dir=tmp_path, faults=faults,
                                   controller=Scripted(lambda t, p: ([0.2, 0.2], [0.0, 0.0])),
                                   on_start=lambda exp: holder.update(exp=exp))
    assert "r0" in result.stop_reason and not result.completed
    t_stop = result.halted_at
    assert t_stop < 3.0 + 1.0
    survivor = fleet.robots["r1"].firmware
    assert survivor.commands(Command.CLOSE, since=t_stop - 1e-9)[0][0] <= t_stop + CYCLE
    # the cut-off robot never heard the stop: the firmware (its watchdog, or the session ending
    # with the link as on TCP) is the last resort, and its wheels are still within 2.5 s
    dead = fleet.robots["r0"].firmware
    clock = holder["exp"].clock
    clock.sleep(2.5)
    dead.tick(clock.now())
    assert dead.velocity[0] == pytest.approx(0.0, abs=1e-6)
    assert dead.counters.watchdog_trips >= 1 or dead.state is not State.OPEN


def test_deadline_misses_are_counted(tmp_path):
    clock = SimClock()

    def slow(t, poses):
        if 1.0 <= t < 1.5:
            clock.sleep(0.25)  # this tick's compute overran its period
        return [0.05, 0.05], [0.0, 0.0]

    result, _ = run_experiment(two_robots(steps=40), clock=clock, run_dir=tmp_path, controller=Scripted(slow))
    assert result.completed
    assert result.summary["deadline_misses"] == result.last_tick.deadline_misses >= 1


class Sink(Listener):
    """A user's own sink: added to the run without touching the runner."""

    def __init__(self):
        self.ticks, self.events, self.closed = [], [], []

    def on_tick(self, tick):
        self.ticks.append(tick)

    def on_event(self, t, kind, text):
        self.events.append(kind)

    def close(self, final, reason):
        self.closed.append((final, reason))


def test_a_listener_hears_every_tick_the_events_and_one_close(tmp_path):
    clock, sink = SimClock(), Sink()

    def slow(t, poses):
        if 1.0 <= t < 1.2:
            clock.sleep(0.25)  # a missed deadline: an event every listener hears
        return [0.05, 0.05], [0.0, 0.0]

    result, _ = run_experiment(two_robots(steps=30), clock=clock, run_dir=tmp_path, controller=Scripted(slow),
                               listeners=[sink])
    assert result.completed and result.summary["steps_done"] == 30 and result.summary["stop_reason"] == "completed"
    assert [t.step for t in sink.ticks] == list(range(1, 31)) and "deadline" in sink.events
    [(final, reason)] = sink.closed
    assert reason == result.stop_reason == "completed" and final == result.last_tick and final.step == 30
    assert all(r.v_cmd == 0.0 and r.link == "closed" for r in final.robots)


def test_a_failing_listener_stops_the_robots_and_every_listener_still_closes(tmp_path):
    class Broken(Sink):
        def on_tick(self, tick):
            if tick.step == 5:
                raise OSError("the bridge went away")

    broken, after = Broken(), Sink()
    holder = {}
    with pytest.raises(OSError, match="went away"):
        run_experiment(two_robots(steps=30), clock=SimClock(), run_dir=tmp_path, controller=DRIVE,
                       listeners=[broken, after], on_start=lambda exp: holder.update(exp=exp))
    assert holder["exp"].supervisor.halted
    assert len(broken.closed) == len(after.closed) == 1 and "the bridge went away" in after.closed[0][1]
    assert_run_folder_complete(tmp_path, 5, "the bridge went away")


def test_a_missing_port_is_refused_before_any_robot_is_touched(tmp_path):
    from drivers.errors import LinkError

    config = two_robots()
    robots = (config.robots[0], replace(config.robots[1], port="/dev/ttyDOESNOTEXIST"))
    with pytest.raises(LinkError, match="ttyDOESNOTEXIST"):
        run_experiment(replace(config, robots=robots), clock=SimClock(), run_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()


# --- what a robot's own SIPs say (issue 11) -----------------------------------------------------



@pytest.mark.parametrize("fault, reason", [
    (Faults(wheel_stall=(3.0, 100.0)), "stall on r1: both wheels stalled (SIP stall bits 0x0101)"),
    (Faults(battery_drop=(3.0, 0.0)), "battery low on r1: 0.0 V, below the floor of 11 V"),
])
def test_a_robot_reporting_a_stall_or_a_flat_battery_stops_the_run(tmp_path, fault, reason):
    result, fleet = run_experiment(two_robots(steps=200), clock=SimClock(), run_dir=tmp_path, faults={"r1": fault},
                                   controller=DRIVE)
    assert result.stop_reason == reason and not result.completed
    t_stop = result.halted_at
    assert 3.0 <= t_stop - fleet.robots["r1"].firmware.t0 <= 3.0 + 2 * CYCLE  # the first SIP that says so
    assert_stopped_within_one_cycle(fleet, t_stop)
    assert json.loads((tmp_path / "summary.json").read_text())["stop_reason"] == reason


def test_a_stall_is_driven_through_when_the_config_says_so(tmp_path):
    from p3dx_hil.config.run import SafetyConfig

    config = two_robots(steps=60, safety=SafetyConfig(stop_on_stall=False))
    result, _ = run_experiment(config, clock=SimClock(), run_dir=tmp_path,
                               faults={"r1": Faults(wheel_stall=(3.0, 100.0))}, controller=DRIVE)
    assert result.completed


def test_an_impossible_jump_is_a_link_fault_not_a_pose_to_restart_on(tmp_path):
    # a 10 m jump in one SIP: the filter rejected it, then restarted on it after 5 SIPs and drove there
    result, fleet = run_experiment(two_robots(steps=200), clock=SimClock(), run_dir=tmp_path,
                                   faults={"r0": Faults(pose_jump=(3.0, 10.0))}, controller=DRIVE)
    assert result.stop_reason.startswith("impossible motion on r0: its odometry moved ")
    moved = float(result.stop_reason.split("moved ")[1].split(" m")[0])
    assert 5.0 < moved < 10.1  # 10 m, seen through the 15-bit counter's wrap window
    assert "m more than the clamp allows (a link fault, not a pose)" in result.stop_reason
    assert_stopped_within_one_cycle(fleet, result.halted_at)
    assert result.halted_at - fleet.robots["r0"].firmware.t0 <= 3.0 + 2 * CYCLE


def test_a_healthy_run_trips_none_of_the_sip_checks(tmp_path):
    result, _ = run_experiment(two_robots(steps=100), clock=SimClock(), run_dir=tmp_path,
                               controller=Scripted(lambda t, p: ([0.4, 0.4], [0.4, -0.4])))
    assert result.completed, result.stop_reason


def test_the_safety_distance_check_names_the_same_pair_with_numpy_s_screen_as_pair_by_pair():
    """Many robots: numpy clears the pairs far apart before the exact check; the stop (or none) is the one the
    exact check of every pair in order gives, near the limit, at a robot's very position, with NaN."""
    from itertools import combinations

    from p3dx_hil.core import supervisor as sv
    from p3dx_hil.core.supervisor import Check, Supervisor

    rng = np.random.default_rng(7)
    guard = Supervisor([], safety_distance=0.6, decel=0.3, cycle=0.1)

    def pair_by_pair(views):
        saved, sv.SCREEN_FROM = sv.SCREEN_FROM, 10**9
        try:
            return guard.check(views, [0.0] * len(views), [0.0] * len(views))
        finally:
            sv.SCREEN_FROM = saved

    stops = 0
    for trial in range(400):
        n = int(rng.integers(6, 20))
        xy = rng.uniform(-4, 4, (n, 2))
        v = rng.normal(0, 0.3, (n, 2))
        views = [Check(f"r{i}", float(xy[i, 0]), float(xy[i, 1]), False, None, float(v[i, 0]), float(v[i, 1]))
                 for i in range(n)]
        if trial % 4 == 1:  # a pair put right at the limit (standing: the reach is 0)
            a, b = views[0], views[1]
            views[1] = replace(b, x=a.x + 0.6, y=a.y, vx=a.vx, vy=a.vy)
        if trial % 4 == 2:  # two at the same place, and a robot with no position
            views[2] = replace(views[3], name="r2")
            views[4] = replace(views[4], x=math.nan)
        screened = guard.check(views, [0.0] * n, [0.0] * n)
        exact = pair_by_pair(views)
        assert (screened is None) == (exact is None) and str(screened) == str(exact), trial
        assert len(list(guard._pairs_near(views))) <= len(list(combinations(views, 2)))
        stops += screened is not None
    assert 50 < stops < 400  # both outcomes were tried
