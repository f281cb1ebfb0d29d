"""A persistent learning session's robots and how they reach each episode's starts (`SessionRobots`): moved
there on a simulator (SIM_SET_POSE), put there by the operator, or driven there (`drive_to_starts`); and the
starts an episode is drawn at (`draw_starts`).

The drive to the starts (`reset: drive`) takes one robot at a time through the run loop.

The homing is a run of `Experiment` whose controller is `controllers.homing.Homing`: every check of `run`
holds while a robot drives (the clamp, a non-finite command, stale links and faults, the SIPs, the
supervisor's separation guard at the config's safety distance), every way out stops every robot, and the
drive has its own run folder. The order is chosen first so that no robot's straight path passes within
the safety distance (plus the braking reach the guard allows for) of another robot; if none exists, or a
robot does not reach its start within its time budget, or the guard or a link stops the run, every robot
is stopped for good and `HomingFailed` says which robot was where.

What the robots do is read from their odometry: the starts are reached in the odometry's frame, which
drifts from the floor's episode after episode (an operator checks them every so often; see docs/learning.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, NoReturn, cast

import numpy as np

from controllers.homing import Blocked, Homing, HomingGains, Pose, homing_order
from drivers.clock import Clock
from drivers.errors import LinkFault, P3dxError
from drivers.health import LinkState
from drivers.robot import P3dx
from p3dx_hil.agents.protocol import Part
from p3dx_hil.compose.runner import Robots, open_experiment, open_robots
from p3dx_hil.config.learn import RESETS
from p3dx_hil.config.run import RunConfig
from p3dx_hil.core.loop import Experiment
from p3dx_hil.core.schedule import OneDecision
from p3dx_hil.core.stops import StopKind, kind_of
from p3dx_hil.learning.errors import CannotPlace

HOMED = "homed"  # how a homing run that brought every robot to its start ends
STANDING = (0.01, 0.02)  # m/s, rad/s: a robot this slow (filtered) stands, and the next may go


PLACEMENTS = RESETS  # how a persistent session's robots reach an episode's starts


class SessionRobots:
    """The robots of a session that outlives its episodes (a simulator that takes one client per run, a real
    robot), connected at the first episode, and how each episode's starts are reached: "auto" (SIM_SET_POSE on
    a simulator), "manual" (the operator puts each robot there: `ask` says where and waits for Enter) or
    "drive" (each robot driven there by `homing`; for the first episode from where it stands at connect, the
    config's start pose)."""

    def __init__(self, config: RunConfig, clock: Clock, run_dir: Path, part: Part, how: str,
                 ask: Callable[[str], object], homing: HomingGains) -> None:
        if how not in PLACEMENTS:
            raise ValueError(f"placement {how!r}: one of {', '.join(PLACEMENTS)}")
        if how == "drive" and part.peers is not None:
            raise ValueError("placement 'drive' drives every robot from this process: not with peers (use 'manual')")
        self.config, self.clock, self.run_dir, self.part = config, clock, run_dir, part
        self.how, self.ask, self.homing = how, ask, homing
        self.robots: Robots | None = None  # once connected
        self._stack = ExitStack()

    def place(self, config: RunConfig, run_dir: Path, episode: int, last_stop: str | None) -> None:
        """The robots at `config`'s starts for `episode`: on a simulator put there on connect the first time and
        moved there (SIM_SET_POSE), standing, after; a real robot connected where the session's config says it
        stands, then, every episode, put there by the operator or driven there (the drive recorded in
        `run_dir/homing`; after an episode that stopped on the safety distance, once the operator says the floor
        is clear). Robots the last episode's safety stop paused are enabled again once placed."""
        if self.robots is None:
            # a simulator puts them at the starts on connect; a real robot stands where the config says it does
            # until the operator moves it, or the drive does
            at = config if self.how == "auto" else self.config
            self.robots = self._stack.enter_context(open_robots(at, clock=self.clock, run_dir=self.run_dir,
                                                                part=self.part))  # captures: one for the session
            if self.how == "auto":
                return
        halted = [d.name for d in self.robots.drivers if d.health.state is LinkState.CLOSED]
        if halted:
            raise CannotPlace(f"{', '.join(halted)} stopped for good ({last_stop}): a new session "
                              "(a new FormationEnv) connects them again")
        drivers = {d.name: d for d in self.robots.drivers}
        starts = {rc.name: rc.start_pose for rc in config.robots if rc.name in drivers}
        real = [n for n, d in drivers.items() if not d.simulator]
        if self.how == "auto" and real:
            raise CannotPlace(f"{', '.join(real)} cannot be moved to the next start by SIM_SET_POSE (not a simulator): "
                              "place real robots by hand (learn's reset: manual, FormationEnv(placement='manual')) "
                              "or drive them there (reset: drive)")
        wait_standing(list(drivers.values()), self.clock)
        if self.how == "drive":  # the odometry goes on: where it says the robot stands is where the episode starts
            if kind_of(last_stop) is StopKind.SAFETY_DISTANCE:  # nothing drives near people without a look first
                self.ask(f"episode {episode}: the last one stopped on the safety distance ({last_stop}); check that the "
                         "floor around the robots is clear, then press Enter to drive them to their starts ")
            self._resume(drivers.values())
            drive_to_starts(config, self.robots, clock=self.clock, run_dir=run_dir / "homing", gains=self.homing)
            self.robots.connected = [f"{name}: driven to its start {list(pose)} (its odometry's)"
                                     for name, pose in starts.items()]
            return
        if self.how == "manual":
            where = "; ".join(f"{n} at x {p[0]:.2f} m, y {p[1]:.2f} m, heading {math.degrees(p[2]):.0f} deg"
                              for n, p in starts.items())
            self.ask(f"episode {episode}: put {where}, then press Enter ")
        how = "SIM_SET_POSE" if self.how == "auto" else "by the operator"
        self.robots.connected = [f"{name}: placed at {list(drivers[name].relocate(pose))} ({how})"
                                 for name, pose in starts.items()]  # what this episode's events.log says
        self._resume(drivers.values())

    @staticmethod
    def _resume(drivers: Iterable[P3dx]) -> None:
        """The motors of robots a safety stop paused enabled again, now that they stand where the episode starts."""
        for driver in drivers:
            driver.resume()

    def close(self) -> None:
        """Every robot halted (VEL 0, RVEL 0, ENABLE 0, CLOSE) and let go; the next `place` connects again."""
        try:
            self._stack.close()
        finally:
            self.robots = None


def wait_standing(drivers: Sequence[P3dx], clock: Clock, timeout: float = 5.0) -> None:
    """Until every robot's SIPs show it standing (its zero command has taken), at most `timeout` s."""
    end = clock.now() + timeout
    while True:
        for d in drivers:
            if not d.threaded:
                d.poll()
        moving = [d.name for d in drivers
                  if d.latest is None or abs(d.latest.odometry.v) > 0.005 or abs(d.latest.odometry.omega) > 0.01]
        if not moving:
            return
        if clock.now() >= end:
            raise LinkFault(f"{', '.join(moving)} still moving {timeout:g} s after the episode's end")
        clock.sleep(0.05)


def draw_starts(nominal: Sequence[Pose], spread: tuple[float, float], safety_distance: float,
                rng: np.random.Generator) -> list[Pose]:
    """The nominal start poses plus a uniform spread of +/- (m, rad), drawn again while two would start closer
    than 1.5 safety distances."""
    poses = np.array(nominal, float)
    position, heading = spread
    for _ in range(100):
        starts = poses + rng.uniform(-1.0, 1.0, poses.shape) * [position, position, heading]
        gaps = [math.dist(a[:2], b[:2]) for i, a in enumerate(starts) for b in starts[i + 1:]]
        if min(gaps, default=math.inf) > 1.5 * safety_distance:
            return [(float(s[0]), float(s[1]), float(s[2])) for s in starts]
    raise ValueError(f"cannot draw starts {1.5 * safety_distance:g} m apart with a spread of {position:g} m")


@dataclass(frozen=True)
class RobotIdentity:
    """A robot of an episode as it said it is: its identity line, its URL, its dead time (s) at the time."""

    identity: str | None
    url: str
    dead_time_s: float


def identities(experiment: Experiment | None) -> dict[str, RobotIdentity]:
    """Who the episode's robots (of `experiment`, None: none) said they are, where they are reached, and the dead
    time each runs on now."""
    out = {}
    for robot in experiment.robots if experiment is not None else ():
        identity = robot.driver.identity
        out[robot.name] = RobotIdentity(
            None if identity is None else f"{identity.name} ({identity.robot_class} {identity.subclass})",
            robot.driver.url, robot.dead_time.estimate)
    return out


def episode_config(config: RunConfig, options: Mapping[str, Any], spread: tuple[float, float],
                   rng: np.random.Generator) -> RunConfig:
    """`config` for one episode: its robots' starts (`options["starts"]`, else drawn by `draw_starts`) and the
    emulators' noise seed (`options["emulator_seed"]`, else drawn), both from `rng` where not given."""
    starts = ([tuple(map(float, s)) for s in options["starts"]] if "starts" in options else
              draw_starts([rc.start_pose for rc in config.robots], spread, config.safety_distance, rng))
    if len(starts) != len(config.robots):
        raise ValueError(f"options['starts']: {len(starts)} poses for {len(config.robots)} robots")
    emulator_seed = int(options.get("emulator_seed", rng.integers(2**31)))
    robots = tuple(replace(rc, start_pose=cast(Pose, pose)) for rc, pose in zip(config.robots, starts, strict=True))
    return replace(config, robots=robots, emulator=replace(config.emulator, seed=emulator_seed))


class HomingFailed(P3dxError):
    """The robots could not be driven to the next starts; every robot is stopped for good."""


def drive_to_starts(config: RunConfig, robots: Robots, *, clock: Clock, run_dir: Path, gains: HomingGains) -> None:
    """Drive `robots` (connected, standing) to the start poses of `config`'s robots, one at a time, and leave
    them standing there, enabled; the run recorded in `run_dir`. Each robot's budget counts from its turn."""
    limits = config.limits
    gains = replace(gains, speed=min(gains.speed, limits.v_max), turn_rate=min(gains.turn_rate, limits.w_max))
    goals = [rc.start_pose for rc in config.robots]
    names = [rc.name for rc in config.robots]
    budgets = [gains.budget(_standing(d), goal) for d, goal in zip(robots.drivers, goals, strict=True)]
    config = replace(config, steps=math.ceil(sum(budgets) / config.dt))  # the records' steps_total: the budgets'
    homing = Homing(goals, gains)
    with open_experiment(config, clock=clock, run_dir=run_dir, controller=homing, robots=robots,
                         schedule=OneDecision()) as (experiment, _):
        experiment.start()
        experiment.sense()
        order = homing_order([m.state.pose for m in experiment.team], goals, _clearance(experiment, gains))
        if isinstance(order, Blocked):
            b = order
            cycle = " -> ".join(names[i] for i in (*b.cycle, b.cycle[0]))
            _fail(experiment, f"homing: no order drives each robot to its start along a straight path clear of the "
                              f"others ({cycle}: each must go before the next; {names[b.robot]}'s path comes "
                              f"{b.gap:.2f} m from {names[b.by]} at ({b.at[0]:.2f}, {b.at[1]:.2f}) m): place the robots "
                              f"by hand (reset: manual)")
        queue = list(order)
        homing.active, since = queue.pop(0), clock.now()
        while True:
            i = homing.active
            assert i is not None
            state = experiment.team[i].state
            if gains.reached(state.pose, goals[i]) and abs(state.v) < STANDING[0] and abs(state.omega) < STANDING[1]:
                if not queue:
                    break
                i = homing.active = queue.pop(0)
                since = clock.now()
            elif clock.now() - since > budgets[i]:
                _fail(experiment, f"homing: {names[i]} did not reach its start ({_pose(goals[i])}) within its "
                                  f"budget of {budgets[i]:.0f} s")
            reason = experiment.advance()
            if reason:
                _fail(experiment, f"homing {names[i]} to its start ({_pose(goals[i])}): {reason}")
            if experiment.done:
                _fail(experiment, f"homing: {names[i]} did not reach its start ({_pose(goals[i])}) within the "
                                  f"budgets' {config.steps} ticks")
        experiment.close(HOMED, release=False)


def _standing(driver: P3dx) -> Pose:
    """Where a standing robot's latest SIP says it is (world frame)."""
    assert driver.latest is not None, "a standing robot has reported"
    return driver.latest.pose


def _clearance(experiment: Experiment, gains: HomingGains) -> float:
    """m a path must keep from another robot: the guard's safety distance and the reach it allows for, at
    the homing's speed (one cycle and the braking distance), and the position tolerance."""
    s = experiment.supervisor
    return (s.safety_distance + gains.speed * s.cycle + gains.speed**2 / (2 * s.decel)
            + gains.position_tolerance)


def _fail(experiment: Experiment, why: str) -> NoReturn:
    """Stop every robot for good, close the run's records, and raise the one line that says where each stood."""
    where = "; ".join(f"{m.name} at ({_pose(m.state.pose)})" for m in experiment.team)
    result = experiment.close(why)
    raise HomingFailed(f"{why}; {where}: every robot stopped (the drive's record: {result.run_dir})")


def _pose(pose: Pose) -> str:
    return f"{pose[0]:.2f}, {pose[1]:.2f} m, {math.degrees(pose[2]):.0f} deg"
