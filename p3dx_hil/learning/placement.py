"""A session's robots driven to an episode's starts (`reset: drive`), one at a time, through the run loop.

The homing is a run of `Experiment` whose controller is `controllers.homing.Homing`: every check of `run`
holds while a robot drives (the clamp, a non-finite command, stale links and faults, the SIPs, the
supervisor's separation guard at the config's safety distance), every way out stops every robot, and the
drive has its own run folder. The order is chosen first so that no robot's straight path passes within
the safety distance (plus the braking reach the guard allows for) of another robot; if none exists, or a
robot does not reach its start within its time budget, or the guard or a link stops the run, every robot
is stopped for good and `HomingFailed` says which robot was where.

What the robots do is read from their odometry: the starts are reached in the odometry's frame, which
drifts from the floor's episode after episode (an operator checks them every so often; see the README).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import NoReturn

from controllers.homing import Blocked, Homing, HomingGains, Pose, homing_order
from drivers.clock import Clock
from drivers.errors import P3dxError
from drivers.robot import P3dx
from p3dx_hil.compose.runner import Robots, open_experiment
from p3dx_hil.config.run import RunConfig
from p3dx_hil.core.loop import Experiment
from p3dx_hil.core.schedule import OneDecision

HOMED = "homed"  # how a homing run that brought every robot to its start ends
STANDING = (0.01, 0.02)  # m/s, rad/s: a robot this slow (filtered) stands, and the next may go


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
