"""The run loop of the formation experiment, steppable: `start`, then `sense` and `act` each tick, `wait`
between ticks, `close` on every way out.

Each tick: latest SIP of every robot -> odometry filter -> where each robot will be when the tick's
command acts (`sense`: the team, their plans, the controller's errors and policy) -> the given actions or
the policy's through eq. 22 -> the supervisor's checks -> the driver's clamp -> VEL/RVEL out (`act`); then
one frozen snapshot goes to every listener (`p3dx_hil.core.listener`: the recorder first, then the telemetry
and any sink of the caller's). The RL environment and the learner drive it so, one decision a tick.

`run` drives it with the controller's own policy, and by default (`cycle: sip`) each robot's command
follows that robot's own SIP, as ARIA chains its task cycle to each SIP: `turns` computes robot i's command
when its SIP has been handled, from its fresh pose and the others' states predicted to that instant, so no
pose is older than the SIP's handling (`cycle: timer`: every command at the tick's start, from poses up to
a SIP cycle old). The records stay one row a tick, at the tick's start; the checks run at every command and
at every tick's end, so a robot whose SIPs stop trips the stale-link stop on time.

On a `SimClock` the loop sleeps on the simulated clock, which steps the embedded emulators, so the whole
chain runs in lock-step.
"""

from __future__ import annotations

import gc
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, cast

import numpy as np

from controllers.deployment import Control, ControlStep, FormationController, Plan, step_planned
from drivers.capture import FIRST_READ, RUN_START, WireCapture
from drivers.clock import Clock
from drivers.errors import LinkFault
from drivers.health import LinkState
from drivers.robot import P3dx
from p3dx_hil.agents.protocol import AgentProtocol
from p3dx_hil.agents.transport import Transport
from p3dx_hil.config.run import RunConfig
from p3dx_hil.core.estimation import filter_noise
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.signals import reason_of, uninterrupted
from p3dx_hil.core.snapshot import RobotSnapshot, TickSnapshot, separation_measures
from p3dx_hil.core.supervisor import Supervisor
from p3dx_hil.core.team import COMPLETED, LocalRobot, Member, dead_time_estimator
from p3dx_hil.record.folder import RunRecorder

# s a tick of one decision for all robots (`act`) waits past its start for a SIP that is late; then it goes on
# with the pose it has (a lost SIP must not cost the tick)
SIP_GRACE_S = 0.03


@dataclass
class RunResult:
    """How a run ended and where its records are."""

    stop_reason: str
    steps: int
    summary: dict[str, Any]
    run_dir: Path
    last_tick: TickSnapshot | None = None
    completed: bool = False
    halted_at: float | None = None  # clock time at which every robot was sent its stop


@dataclass(frozen=True)
class Sensed:
    """A tick up to its decision: its step, run time `t` and clock time `now`, every member's plan and record
    (its state, on the command in force), and the controller's step on them (its errors, and the policy's
    actions and commands)."""

    step: int
    t: float
    now: float
    plans: tuple[Plan, ...]
    control: ControlStep
    robots: tuple[RobotSnapshot, ...]


class Experiment:
    """One run of the loop: robots already connected, a controller, a clock, the recorder and other listeners.

    The recorder is the first listener and the run's own record (`RunResult.summary`, `run_dir`); every
    listener hears each tick, each event and the close, in order.

    With `peers`, this is one agent of several: it drives only the robots named in `local` (their
    drivers, in that order) and hears the others' states through the transport (of its `episode`, in a
    learning session); it stops when any of them stops or falls silent for `peer_timeout`, and tells them
    when it stops.
    """

    def __init__(
        self,
        config: RunConfig,
        drivers: Sequence[P3dx],
        controller: Control,
        clock: Clock,
        recorder: RunRecorder,
        listeners: Sequence[Listener] = (),
        phase_of: Callable[[float], str] = lambda t: "",
        *,
        peers: Transport | None = None,
        local: Sequence[str] | None = None,
        policy: str = "",
        captures: Sequence[WireCapture] = (),
        episode: int = 0,
    ) -> None:
        self.config, self.controller, self.clock = config, controller, clock
        self.captures = tuple(captures)  # marked where the filters start and at t = 0, for `p3dx-hil replay`
        self.recorder, self.phase_of = recorder, phase_of
        self.listeners: tuple[Listener, ...] = (recorder, *listeners)
        names = [rc.name for rc in config.robots]
        local_names = list(local) if local is not None else names
        noise = filter_noise(config)
        self.robots = [LocalRobot(name, d, noise, dead_time_estimator(config, d), config.dead_time is None)
                       for name, d in zip(local_names, drivers, strict=True)]
        self.agents = None if peers is None else AgentProtocol(
            peers, [n for n in names if n not in local_names], policy, config.agents.peer_timeout, episode)
        members: dict[str, Member] = {r.name: r for r in self.robots}
        members.update({p.name: p for p in (self.agents.peers if self.agents else ())})
        self.team: list[Member] = [members[n] for n in names]  # in the config's order, as the controller's rows
        decels = [d.config.trans_decel / 1000.0 for d in drivers if d.config is not None and d.config.trans_decel]
        safety = config.safety
        self.supervisor = Supervisor(drivers, config.safety_distance, min(decels, default=0.3), config.dt,
                                     stop_on_stall=safety.stop_on_stall, battery_floor=safety.battery_floor,
                                     v_max=config.limits.v_max, max_jump=safety.max_jump,
                                     on_event=lambda kind, message: recorder.event(self._t(), kind, message))
        self.offsets = [rc.offset for rc in config.robots]
        self.deadline_misses = 0
        self.min_separation = math.inf
        self.last_tick: TickSnapshot | None = None
        self.step = 0
        self.result: RunResult | None = None
        self._t0 = self._deadline = 0.0
        self._sensed: Sensed | None = None
        self.on_sip = config.cycle == "sip"  # `run`'s commands follow each robot's SIP (`turns`)
        self._arrivals = threading.Event()  # set by the drivers' readers on every SIP
        for d in drivers:
            d.arrivals = self._arrivals

    # -- the run's own driver -----------------------------------------------------------------------

    def run(self) -> RunResult:
        """Run to the configured number of steps or to the first stop; always halts every robot."""
        reason = COMPLETED
        try:
            self.start(chained=self.on_sip)
            for _ in range(self.config.steps):
                self.sense()
                reason_now = self.turns() if self.on_sip else self.act()
                if reason_now:
                    reason = reason_now
                    break
                if not self.on_sip:
                    self.wait()
        except BaseException as exc:  # every way out stops the robots first, then it goes on up
            reason = reason_of(exc)
            raise
        finally:
            self.close(reason)
        assert self.result is not None
        return self.result

    # -- the steps ------------------------------------------------------------------------------------

    def start(self, chained: bool = False) -> None:
        """Every filter starts from a real SIP, not from a guess; every peer has been heard from; t = 0.

        Alone, t = 0, and so every tick's start, is put in the SIP cycle: with one decision a tick (`act`), when
        the SIP before the longest gap between the local robots' SIPs is due (each tick then waits for it, at
        most SIP_GRACE_S), so every pose is as fresh as one decision allows; `chained` (`turns`), midway in that
        gap, so no SIP's jitter moves a command from one tick's row to the next. An agent starts as the others
        leave the barrier, so that the team's ticks stay in step (a turn follows its SIP all the same)."""
        self._mark(FIRST_READ)
        timeout = 2.0
        end = self.clock.now() + timeout
        while True:
            self._read_all()
            missing = [r.name for r in self.robots if not r.started]
            if not missing:
                break
            if self.clock.now() >= end:
                raise LinkFault(f"no SIP from {', '.join(missing)} within {timeout:g} s of connecting")
            self.clock.sleep(0.01)
        if not self.clock.simulated:  # what lives now lives on: the collector's passes skip it (shorter pauses)
            gc.collect()
            gc.freeze()
        if self.agents is not None:
            self.agents.wait_for_peers(self.robots, self._read_all, self.clock, self.config.dt,
                                       self.config.agents.start_timeout)
        if self.agents is None:  # the other agents left the barrier with us: our ticks stay in step with theirs
            self.clock.sleep(self._tick_phase(chained) - self.clock.now())
            self._read_all()
        if chained:  # every robot's first turn waits for a SIP of the run
            for robot in self.robots:
                robot.skip_sip()
        self._t0 = self._deadline = self.clock.now()
        self.recorder.start()
        self._mark(RUN_START)

    def sense(self) -> Sensed:
        """The next tick up to its decision: fresh SIPs, the team as it will be when the tick's command acts,
        and the controller's step on it (its errors; its policy's commands unless `act` is given others)."""
        self.step = k = self.step + 1
        self._read_all()
        now = self.clock.now()
        t = (k - 1) * self.config.dt if self.clock.simulated else now - self._t0
        self._view(now)
        for i, r in enumerate(self.robots):
            r.maybe_identify(k, i)
        plans = tuple(m.plan(now) for m in self.team)
        control = step_planned(self.controller, t, now, plans, [m.ahead for m in self.team])
        errors = np.asarray(control.errors if control.errors is not None else np.zeros((len(self.team), 4)))
        robots = tuple(m.snapshot(float(np.linalg.norm(errors[i])) if errors.size else 0.0, now)
                       for i, m in enumerate(self.team))
        self._sensed = Sensed(k, t, now, plans, control, robots)
        return self._sensed

    def act(self, actions: np.ndarray | None = None, share: Mapping[str, Mapping[str, Any]] | None = None) -> str | None:
        """Finish the sensed tick: each robot's command from `actions` (N, 2), the u_i of eq. 22 (the
        controller must be a `FormationController`), or from the controller's policy when None; the checks;
        the commands out (or every robot stopped); the other agents told (`share`: what a local robot's
        message adds, by name); the snapshot to every listener. Returns why the run must stop, or None."""
        sensed = self._sensed
        assert sensed is not None, "act() before sense()"
        self._sensed = None
        now, control = sensed.now, sensed.control
        if actions is not None:  # each robot's row of the step it was sensed in, with the given u_i
            control = cast(FormationController, self.controller).command(control, actions)
        v, omega = np.asarray(control.v, float), np.asarray(control.omega, float)
        reason = self._check(now, {i: (float(v[i]), float(omega[i])) for i, m in enumerate(self.team)
                                   if isinstance(m, LocalRobot)})
        if reason:  # stop our robots now; close their ports only after the other agents are told
            self.supervisor.halt(reason, now, close=self.agents is None)
        else:
            for m, vi, wi in zip(self.team, v, omega, strict=True):
                if isinstance(m, LocalRobot):
                    m.command(float(vi), float(wi), now)
        if self.agents is not None:
            self._tell(sensed, control, reason, now, share)
        self._record(sensed, control, reason)
        return reason

    def turns(self) -> str | None:
        """Finish the sensed tick on the robots' own SIPs: until the tick's end each local robot is commanded
        whenever a SIP no command came from yet has been handled (once a tick, as its SIPs come), by the
        controller's policy on its fresh pose and every other member predicted to that instant, after the
        supervisor's checks with the commands in force. At the tick's end the checks again (a robot whose SIPs
        stopped is stale on time), then the tick's row. Returns why the run must stop, or None; a stop halts
        every robot at once."""
        sensed = self._sensed
        assert sensed is not None, "turns() before sense()"
        self._sensed = None
        end = self._deadline + self.config.dt
        reason: str | None = None
        while True:
            now = self.clock.now()
            for robot in [r for r in self.robots if r.fresh]:
                reason = self._turn(robot, sensed.step, now)
                if reason:
                    break
            if reason or now >= end:
                break
            self._await_sip(self.robots, end)
            self._read_all()
        if not reason:
            now = self.clock.now()
            self._view(now)
            reason = self._check(now, {})
        if reason:
            self.supervisor.halt(reason, self.clock.now(), close=self.agents is None)
            if self.agents is not None:
                self._tell(sensed, sensed.control, reason, self.clock.now())
        self._record(sensed, sensed.control, reason)
        self._deadline = end
        late = self.clock.now() - end
        if late > self.config.dt / 2:  # the tick's records ran half into the next: count it, keep the SIP phase
            self.deadline_misses += 1
            self._event(self._t(), "deadline", f"tick {self.step} ended {late:.4f} s late")
            self._deadline += math.floor(late / self.config.dt + 0.5) * self.config.dt
        return reason

    def wait(self) -> None:
        """Sleep to the next tick's deadline; a missed one is counted and re-anchored, not caught up in a burst."""
        self._deadline += self.config.dt
        now = self.clock.now()
        if now > self._deadline:
            self.deadline_misses += 1
            self._event(self._t(), "deadline", f"tick {self.step} ended {now - self._deadline:.4f} s late")
            self._deadline = now
        elif self.clock.simulated:  # through every SIP due before it, each stamped as it comes (as a reader thread's)
            while self.clock.now() < self._deadline:
                self._await_sip(self.robots, self._deadline)
                self._read_all()
        else:
            self.clock.sleep(self._deadline - now)
        self._await_fresh()

    def close(self, reason: str, release: bool = True) -> RunResult:
        """Every robot stopped (the first cause wins over how the loop ended), the other agents told, the ports
        let go, every listener closed. Idempotent: the first close's result stands.

        `release=False` ends one episode of a session whose robots go on (a learning session on a simulator or
        real robots): unless the supervisor stopped them for good already, each robot is only commanded to
        stand (VEL 0, RVEL 0) and stays connected and enabled for the next episode's run."""
        if self.result is not None:
            return self.result
        with uninterrupted():  # a second Ctrl-C must not cut the stop or the records short
            stand = not release and not self.supervisor.halted
            if stand:
                try:
                    for robot in self.robots:
                        robot.driver.stop()
                except Exception:  # a robot that cannot be told to stand is stopped for good
                    stand = False
            if not stand:
                self.supervisor.halt(reason, self.clock.now(), close=False)  # every robot's stop goes out first,
            why = self.supervisor.reason or reason
            if self.agents is not None:  # then the other agents hear of it,
                self.agents.announce_stop(self.robots, self.step + 1, self._t(), self.clock.now(), why)
            if not stand:
                self.supervisor.halt(why)  # then the ports are let go
            final = self._final_tick(why)
            self.result = RunResult(stop_reason=why, steps=self.step, summary=self.recorder.summary,
                                    run_dir=self.recorder.out_dir, last_tick=final, completed=reason == COMPLETED,
                                    halted_at=self.supervisor.halted_at)
            self._close_listeners(final, why)
            self.result.summary = self.recorder.summary
        return self.result

    # -- inside a tick --------------------------------------------------------------------------------

    def _turn(self, robot: LocalRobot, k: int, now: float) -> str | None:
        """One robot's command on its fresh SIP (`turns`); why the run must stop instead, or None."""
        self._view(now)
        plans = tuple(m.plan(now) for m in self.team)
        t = now - self._t0
        control = step_planned(self.controller, t, now, plans, [m.ahead if m is robot else None for m in self.team])
        i = self.team.index(robot)
        v, omega = float(np.asarray(control.v)[i]), float(np.asarray(control.omega)[i])
        reason = self._check(now, {i: (v, omega)})
        if reason:
            return reason
        robot.command(v, omega, now)
        if self.agents is not None:
            self.agents.publish(robot, k, t, robot.state, _row(control.errors, i), _row(control.actions, i), None,
                                plans[i], now)
        return None

    def _view(self, now: float) -> None:
        """The team as of `now`: the other agents' latest messages heard, every member's state predicted to it."""
        if self.agents is not None:
            self.agents.hear()
        for member in self.team:
            member.view(now)

    def _check(self, now: float, new: Mapping[int, tuple[float, float]]) -> str | None:
        """The supervisor's checks on the team as viewed last, with the commands in force but for the `new`
        ones (by row); the first agent through the schedule ends the team's run for all."""
        commands = [new.get(i) or _in_force(m) for i, m in enumerate(self.team)]
        reason = self.supervisor.check([m.check(now) for m in self.team], [c[0] for c in commands],
                                       [c[1] for c in commands])
        if not reason and self.agents is not None and self.agents.completed():
            reason = COMPLETED
        return reason

    def _tell(self, sensed: Sensed, control: ControlStep, reason: str | None, now: float,
              share: Mapping[str, Mapping[str, Any]] | None = None) -> None:
        """Every local robot's message of the tick to the other agents (a stop's, if `reason`)."""
        assert self.agents is not None
        for i, m in enumerate(self.team):
            if isinstance(m, LocalRobot):
                extra = dict((share or {}).get(m.name, {}))
                self.agents.publish(m, sensed.step, sensed.t, m.state, _row(control.errors, i),
                                    extra.pop("action", _row(control.actions, i)), reason, sensed.plans[i], now, **extra)
        self.agents.announced = bool(reason)

    def _await_sip(self, waiting: Sequence[LocalRobot], end: float) -> None:
        """Sleep until a robot's SIP has come or to `end`, whichever is first. Real time: the drivers' readers
        wake the loop; lock-step: to the next SIP due of a `waiting` robot (its last one plus its SIP cycle)."""
        now = self.clock.now()
        if self.clock.simulated:
            due = [_next_due(r, now) for r in waiting]
            self.clock.sleep(min([*due, end]) - now)
        elif all(r.driver.threaded for r in self.robots):
            self._arrivals.wait(max(end - now, 0.0))
            self._arrivals.clear()
        else:  # a polled driver on a real clock: look every millisecond
            self.clock.sleep(min(0.001, end - now))

    def _tick_phase(self, chained: bool) -> float:
        """The next clock time a tick starts at (`start`): when the SIP before the longest gap between the local
        robots' SIPs (in a cycle of `dt`) is due, or (`chained`) midway in that gap."""
        now, dt = self.clock.now(), self.config.dt
        due = sorted((_next_due(r, now) - now) % dt for r in self.robots)
        gap, after = max(((b - a) % dt or dt, a) for a, b in zip(due, [*due[1:], due[0]], strict=True))
        return now + (after + (gap / 2 if chained else 0.0)) % dt

    def _await_fresh(self) -> None:
        """A decision for every robot at once waits for each one's SIP of the tick, at most SIP_GRACE_S: the tick
        starts on the SIP's arrival, however late the link brings it (a USB adapter's latency timer: 1-16 ms)."""
        until = self.clock.now() + SIP_GRACE_S
        while (waiting := [r for r in self.robots if not r.fresh]) and self.clock.now() < until:
            self._await_sip(waiting, until)
            self._read_all()

    def _record(self, sensed: Sensed, control: ControlStep, reason: str | None) -> None:
        tick = self._snapshot(sensed, control, reason)
        for listener in self.listeners:
            listener.on_tick(tick)
        self.last_tick = tick

    def _read_all(self) -> None:
        for robot in self.robots:
            state = robot.read()
            if state is not None and not state.accepted:
                self._event(self._t(), "gate", f"{robot.name}: odometry jump rejected")

    def _close_listeners(self, final: TickSnapshot | None, why: str) -> None:
        """Close every listener, also after one fails to close; then raise the first failure."""
        failure: BaseException | None = None
        for listener in self.listeners:
            try:
                listener.close(final, why)
            except BaseException as exc:  # the others still close
                failure = failure or exc
        if failure is not None:
            raise failure

    def _event(self, t: float, kind: str, text: str) -> None:
        for listener in self.listeners:
            listener.on_event(t, kind, text)

    def _t(self) -> float:
        return max(self.clock.now() - self._t0, 0.0) if self._t0 else 0.0

    def _mark(self, text: str) -> None:
        for capture in self.captures:
            capture.mark(text)

    def _snapshot(self, sensed: Sensed, control: ControlStep, reason: str | None) -> TickSnapshot:
        pairs = _pairs(control.adjacency)
        measures = separation_measures([(r.x, r.y) for r in sensed.robots], self.offsets, pairs)
        self.min_separation = min(self.min_separation, measures.min_separation)
        truths = [(r.true_x, r.true_y) for r in sensed.robots]  # as sensed, with the row's poses
        true = None
        if all(math.isfinite(x) for x, _ in truths):  # every robot's truth: a local simulator's, a peer's message
            true = separation_measures(truths, self.offsets, pairs)
        robots = tuple(_commanded(m, r, bool(reason)) for m, r in zip(self.team, sensed.robots, strict=True))
        ref = control.reference
        q0 = (float(ref[0][0]), float(ref[0][1])) if ref is not None else (math.nan, math.nan)
        p0 = np.asarray(ref[1]).reshape(-1)[:2] if ref is not None else None
        path_heading = math.atan2(p0[1], p0[0]) if p0 is not None and np.hypot(*p0) > 1e-6 else math.nan
        return TickSnapshot(
            step=sensed.step, steps_total=self.config.steps, t=sensed.t, robots=robots, reference=q0,
            phase=self.phase_of(sensed.t), separation=measures.separation, min_separation=measures.min_separation,
            separation_error=measures.separation_error, min_separation_so_far=self.min_separation,
            deadline_misses=self.deadline_misses, stop_reason=reason, path_heading=path_heading,
            true_separation=true.separation if true else math.nan,
            true_separation_error=true.separation_error if true else math.nan,
        )

    def _final_tick(self, reason: str) -> TickSnapshot | None:
        last = self.last_tick
        if last is None:
            return None
        robots = tuple(
            RobotSnapshot(**{**r.__dict__, "v_cmd": 0.0, "omega_cmd": 0.0, "link": LinkState.CLOSED}) for r in last.robots
        )
        return TickSnapshot(**{**last.__dict__, "robots": robots, "stop_reason": reason})


def _commanded(member: Member, sensed: RobotSnapshot, stopped: bool) -> RobotSnapshot:
    """A member's record of the tick as sensed, with the command the tick gave a local robot (zero if stopped;
    a peer's is what its agent said)."""
    if not isinstance(member, LocalRobot):
        return sensed
    v, omega = (0.0, 0.0) if stopped else (member.v_cmd, member.omega_cmd)
    return replace(sensed, v_cmd=v, omega_cmd=omega, pose_age_s=member.pose_age)


def _in_force(member: Member) -> tuple[float, float]:
    """The command a member is on: a local robot's last, a peer's as its agent said."""
    return (member.v_cmd, member.omega_cmd) if isinstance(member, LocalRobot) else member.message.command


def _next_due(robot: LocalRobot, now: float) -> float:
    """When the robot's next SIP is due after `now`: its last one plus whole SIP cycles (a hair late, so a
    simulated clock is past the emulator's slot)."""
    last, cycle = robot.tracker.last, robot.sip_cycle
    assert last is not None  # every robot has a SIP: the loop's start
    return last.received_at + max(math.floor((now - last.received_at) / cycle) + 1, 1) * cycle + 1e-9


def _row(values: np.ndarray | None, i: int) -> np.ndarray | None:
    """Robot i's row of a per-robot array of the control step (None: the controller has none)."""
    return None if values is None else np.asarray(values)[i]


def _pairs(adjacency: Any) -> list[tuple[int, int]] | None:
    if adjacency is None:
        return None
    a = np.asarray(adjacency)
    pairs = [(i, j) for i in range(len(a)) for j in range(i + 1, len(a)) if a[i, j]]
    return pairs or None
