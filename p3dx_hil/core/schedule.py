"""When a tick's commands go out: the run loop's two schedules, behind one interface.

`OneDecision` (`cycle: timer`; the RL environment, the learner and the drive to the starts, whose step is one
decision a tick by definition): every robot's command at the tick's start from the tick's sensing, then a
sleep to the next tick, which waits for each robot's SIP of it (at most SIP_GRACE_S). `OnEachSip` (`cycle:
sip`, `run`'s default, as ARIA chains its task cycle to each SIP): until the tick's end each robot is
commanded on its own fresh SIP, from its fresh pose and the others predicted to that instant; the checks run
at every command and at the tick's end, so a robot whose SIPs stop trips the stale-link stop on time.

A schedule owns the tick's deadline and the waiting for SIPs; the loop (`p3dx_hil.core.loop.Experiment`) owns
the team, the checks, the commands and the records, and offers them to the schedule.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

from controllers.deployment import step_planned
from p3dx_hil.agents.protocol import LearnerSays
from p3dx_hil.core.team import LocalRobot

if TYPE_CHECKING:
    from p3dx_hil.core.loop import Experiment, Sensed

# s a tick of one decision for all robots waits past its start for a SIP that is late; then it goes on with
# the pose it has (a lost SIP must not cost the tick)
SIP_GRACE_S = 0.03
# s to the next SIP due that the tick's own controller step (~1 ms at 16 robots) or a dead-time identification
# (a few ms) may start in, between the turns of `OnEachSip`
IDENTIFY_ROOM_S = 0.008


class Schedule(Protocol):
    """How a sensed tick is finished and the next one reached."""

    chained: bool  # commands follow each robot's SIP (the tick's phase is put between SIPs, `tick_phase`)
    deadline: float  # clock time the current tick ends at

    def finish(self, loop: Experiment, sensed: Sensed, actions: np.ndarray | None,
               share: Mapping[str, LearnerSays] | None) -> str | None: ...

    def between(self, loop: Experiment) -> None: ...


class OneDecision:
    """Every robot's command at once, from the tick's sensing; then to the next tick's start."""

    chained = False

    def __init__(self) -> None:
        self.deadline = 0.0

    def finish(self, loop: Experiment, sensed: Sensed, actions: np.ndarray | None,
               share: Mapping[str, LearnerSays] | None) -> str | None:
        """Each robot's command from `actions` (N, 2), the u_i of eq. 22, or the controller's policy when None;
        the checks; the commands out (or every robot stopped); the other agents told; the tick's row."""
        control = sensed.control if actions is None else loop.controller.command(sensed.control, actions)  # type: ignore[attr-defined]
        v, omega = np.asarray(control.v, float), np.asarray(control.omega, float)
        reason = loop.check(sensed.now, {i: (float(v[i]), float(omega[i])) for i, _ in loop.rows})
        if reason:  # stop our robots now (for good, but on the team's completion); the others are told below
            loop.halt(reason, sensed.now)
        else:
            for i, robot in loop.rows:
                robot.command(float(v[i]), float(omega[i]), sensed.now)
        loop.agents.tell(loop.rows, sensed.step, sensed.t, sensed.plans, control.errors, control.actions, reason,
                         sensed.now, share)
        loop.record(sensed, control, reason)
        return reason

    def between(self, loop: Experiment) -> None:
        """Sleep to the next tick's deadline (a missed one is counted and re-anchored, not caught up in a
        burst), then wait for each robot's SIP of the tick, at most SIP_GRACE_S: the tick starts on the SIP's
        arrival, however late the link brings it (a USB adapter's latency timer: 1-16 ms)."""
        clock = loop.clock
        self.deadline += loop.config.dt
        now = clock.now()
        if now > self.deadline:
            loop.missed(now - self.deadline)
            self.deadline = now
        elif clock.simulated:  # through every SIP due before it, each stamped as it comes (as a reader thread's)
            while clock.now() < self.deadline:
                await_sip(loop, loop.robots, self.deadline)
                loop.read_all()
        else:
            clock.sleep(self.deadline - now)
        until = clock.now() + SIP_GRACE_S
        while (waiting := [r for r in loop.robots if not r.fresh]) and clock.now() < until:
            await_sip(loop, waiting, until)
            loop.read_all()


class OnEachSip:
    """Each robot commanded on its own SIP, by the controller's policy; the tick's row at its end."""

    chained = True

    def __init__(self) -> None:
        self.deadline = 0.0

    def finish(self, loop: Experiment, sensed: Sensed, actions: np.ndarray | None,
               share: Mapping[str, LearnerSays] | None) -> str | None:
        """Until the tick's end each local robot is commanded whenever a SIP no command came from yet has been
        handled (once a tick, as its SIPs come), after the supervisor's checks with the commands in force. At
        the tick's end the checks again, then the tick's row. Returns why the run must stop, or None; a stop
        halts every robot at once."""
        if actions is not None:
            raise ValueError("cycle: sip commands each robot by the controller's policy: given actions need cycle: timer")
        clock, end = loop.clock, self.deadline + loop.config.dt
        reason: str | None = None
        while True:
            robot = oldest_fresh(loop.robots)
            if robot is not None:  # its own instant: the turns before it took time on a real clock
                reason = self._turn(loop, robot, sensed.step, clock.now())
                if reason:
                    break
                loop.read_all()  # a SIP that came during the turn competes with those waiting, by its age
                continue
            if clock.now() >= end:
                break
            loop.work_between(sensed, IDENTIFY_ROOM_S)
            await_sip(loop, loop.robots, end)
            loop.read_all()
        if not reason:
            now = clock.now()
            loop.view(now)
            reason = loop.check(now, {})
        if reason:
            loop.halt(reason, clock.now())
            loop.agents.tell(loop.rows, sensed.step, sensed.t, sensed.plans, sensed.control.errors,
                             sensed.control.actions, reason, clock.now())
        loop.record(sensed, sensed.control, reason)
        self.deadline = end
        late = clock.now() - end
        if late > loop.config.dt / 2:  # the tick's records ran half into the next: count it, keep the SIP phase
            loop.missed(late)
            self.deadline += math.floor(late / loop.config.dt + 0.5) * loop.config.dt
        return reason

    def between(self, loop: Experiment) -> None:
        """Nothing: a tick ends at its deadline, and the next one's turns follow the SIPs."""

    @staticmethod
    def _turn(loop: Experiment, robot: LocalRobot, k: int, now: float) -> str | None:
        """One robot's command on its fresh SIP; why the run must stop instead, or None. The team is glanced
        at `now` for the checks, its filters not carried there: a filter's steps are its SIPs and the tick's
        own instants (its start and end), however many robots take turns in between."""
        loop.view(now, carry=False)
        plans = tuple(m.plan(now) for m in loop.team)
        t = now - loop.t0
        control = step_planned(loop.controller, t, now, plans, [m.ahead if m is robot else None for m in loop.team])
        i = loop.team.index(robot)
        v, omega = float(np.asarray(control.v)[i]), float(np.asarray(control.omega)[i])
        reason = loop.check(now, {i: (v, omega)})
        if reason:
            return reason
        robot.command(v, omega, now)
        loop.agents.tell([(i, robot)], k, t, plans, control.errors, control.actions, None, now)
        return None


def oldest_fresh(robots: Sequence[LocalRobot]) -> LocalRobot | None:
    """The robot whose SIP no command came from yet has waited longest (by the driver's stamp), or None: turns
    are served oldest first, so a SIP that came while others' turns ran is not put behind later ones."""
    fresh = [r for r in robots if r.fresh]
    return min(fresh, key=lambda r: r.sip_stamp) if fresh else None


def schedule_for(cycle: str) -> Schedule:
    """The schedule a run config's `cycle` names."""
    return OnEachSip() if cycle == "sip" else OneDecision()


def await_sip(loop: Experiment, waiting: Sequence[LocalRobot], end: float) -> None:
    """Sleep until a robot's SIP has come or to `end`, whichever is first. Real time: the drivers' readers wake
    the loop; lock-step: to the next SIP due of a `waiting` robot (its last one plus its SIP cycle)."""
    clock = loop.clock
    now = clock.now()
    if clock.simulated:
        due = [next_due(r, now) for r in waiting]
        clock.sleep(min([*due, end]) - now)
    elif all(r.driver.threaded for r in loop.robots):
        loop.arrivals.wait(max(end - now, 0.0))
        loop.arrivals.clear()
    else:  # a polled driver on a real clock: look every millisecond
        clock.sleep(min(0.001, end - now))


def tick_phase(robots: Sequence[LocalRobot], now: float, dt: float, chained: bool) -> float:
    """The next clock time a tick starts at: when the SIP before the longest gap between the local robots' SIPs
    (in a cycle of `dt`) is due, so every pose is as fresh as one decision allows, or (`chained`) midway in that
    gap, so no SIP's jitter moves a command from one tick's row to the next."""
    due = sorted((next_due(r, now) - now) % dt for r in robots)
    gap, after = max(((b - a) % dt or dt, a) for a, b in zip(due, [*due[1:], due[0]], strict=True))
    return now + (after + (gap / 2 if chained else 0.0)) % dt


def next_due(robot: LocalRobot, now: float) -> float:
    """When the robot's next SIP is due after `now`: its last one plus whole SIP cycles (a hair late, so a
    simulated clock is past the emulator's slot)."""
    last, cycle = robot.tracker.last, robot.sip_cycle
    assert last is not None  # every robot has a SIP: the loop's start
    return last.received_at + max(math.floor((now - last.received_at) / cycle) + 1, 1) * cycle + 1e-9
