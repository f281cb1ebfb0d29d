"""The run loop of the formation experiment, steppable: `start`, then `sense` and `act` each tick, `wait`
between ticks (or `advance`, all three), `close` on every way out.

Each tick: latest SIP of every robot -> odometry filter -> where each robot will be when the tick's
command acts (`sense`: the team, their plans, the controller's errors and policy) -> the given actions or
the policy's through eq. 22 -> the supervisor's checks -> the driver's clamp -> VEL/RVEL out (`act`); then
one frozen snapshot goes to every listener (`p3dx_hil.core.listener`: the recorder first, then the telemetry
and any sink of the caller's). When the commands go out is the schedule's (`p3dx_hil.core.schedule`: one
decision a tick, or each robot on its own SIP); the loop owns the team, the checks, the commands and the
records. Every driver of the loop (`run`, the RL environment and the learner, the drive to the starts) takes
the same step, `advance`.

On a `SimClock` the loop sleeps on the simulated clock, which steps the embedded emulators, so the whole
chain runs in lock-step.
"""

from __future__ import annotations

import gc
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.deployment import Control, ControlStep, Plan, step_planned
from drivers.capture import FIRST_READ, RUN_START, WireCapture
from drivers.clock import Clock
from drivers.errors import LinkFault
from p3dx_hil.agents.protocol import AgentProtocol, LearnerSays
from p3dx_hil.config.run import RunConfig
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.schedule import Schedule, next_due, tick_phase
from p3dx_hil.core.signals import reason_of, uninterrupted
from p3dx_hil.core.snapshot import RobotSnapshot, Snapshots, TickSnapshot
from p3dx_hil.core.stops import COMPLETED, STANDING_ENDS, StopKind, kind_of
from p3dx_hil.core.supervisor import Supervisor
from p3dx_hil.core.team import LocalRobot, Member
from p3dx_hil.record.folder import RunRecorder
from p3dx_hil.record.unrecorded import UnrecordedRun

_frozen_lock = threading.Lock()
_frozen_runs = 0  # the real-time runs started and not yet closed in this process


def _freeze() -> None:
    """What lives now lives on: the collector's passes skip it, for shorter pauses in the run (real time)."""
    global _frozen_runs
    with _frozen_lock:
        _frozen_runs += 1
        gc.collect()
        gc.freeze()


def _unfreeze() -> None:
    """A run's close: once no other run is going, the frozen objects are the collector's again. An episode's
    parts in reference cycles (the loop, its recorder, its robots) would otherwise outlive it: each episode of
    a real-time learning session froze the one before's for good."""
    global _frozen_runs
    with _frozen_lock:
        _frozen_runs -= 1
        if not _frozen_runs:
            gc.unfreeze()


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


@dataclass
class Sensed:
    """A tick up to its decision: its step, run time `t` and clock time `now`, every member's plan and record
    (its state, on the command in force; |e_i| is put in by the tick's record), and the controller's step on the
    plans (`control`: its errors, and the policy's actions and commands), formed when first asked for: at once
    by one decision a tick, in a gap between SIPs by `OnEachSip`, whose turns form their own (16 robots: ~1 ms
    that held up the SIPs just after the tick's start)."""

    step: int
    t: float
    now: float
    plans: tuple[Plan, ...]
    robots: tuple[RobotSnapshot, ...]
    solve: Callable[[], ControlStep]  # the controller's step on the plans; a function of them alone
    _control: ControlStep | None = None

    @property
    def control(self) -> ControlStep:
        return self.form()

    def form(self) -> ControlStep:
        """The controller's step, formed now if it was not yet."""
        if self._control is None:
            self._control = self.solve()
        return self._control

    @property
    def formed(self) -> bool:
        return self._control is not None


class Experiment:
    """One run of the loop, from built parts (`p3dx_hil.compose.runner.compose` builds them from a config): the
    team (the local robots, connected, and the peers heard through `agents`), the safety supervisor, the
    schedule, the controller, a clock, the recorder and other listeners.

    The recorder is the first listener and the run's own record (`RunResult.summary`, `run_dir`); every
    listener hears each tick, each event and the close, in order. With other agents (`agents` not `Alone`),
    this is one agent of several: it drives only its own robots, hears the others' states, stops when any of
    them stops or falls silent for the peer timeout, and tells them when it stops. `episode_stops`: the kinds of
    stop that end only an episode of a learning session whose robots go on (they are paused, not halted).
    """

    def __init__(self, config: RunConfig, team: Sequence[Member], robots: Sequence[LocalRobot], agents: AgentProtocol,
                 supervisor: Supervisor, schedule: Schedule, controller: Control, clock: Clock,
                 recorder: RunRecorder | UnrecordedRun, listeners: Sequence[Listener] = (),
                 phase_of: Callable[[float], str] = lambda t: "", captures: Sequence[WireCapture] = (),
                 episode_stops: frozenset[StopKind] = frozenset()) -> None:
        self.config, self.controller, self.clock = config, controller, clock
        self.team, self.robots = list(team), list(robots)  # the team in the config's order, as the controller's rows
        self.rows = [(self.team.index(r), r) for r in self.robots]  # each local robot with its row
        self.agents, self.supervisor, self.schedule = agents, supervisor, schedule
        # the stops that end only an episode of a learning session on persistent robots: its robots paused (VEL 0,
        # RVEL 0, ENABLE 0, the link kept) for the next episode; every other stop halts them for good
        self.episode_stops = episode_stops
        self.captures = tuple(captures)  # marked where the filters start and at t = 0, for `p3dx-hil replay`
        self.recorder = recorder
        self.listeners: tuple[Listener, ...] = (recorder, *listeners)
        self.snapshots = Snapshots([rc.offset for rc in config.robots], config.steps, phase_of)
        self.deadline_misses = 0
        self.last_tick: TickSnapshot | None = None
        self.step = 0
        self.result: RunResult | None = None
        self.t0 = 0.0
        self._sensed: Sensed | None = None
        self._frozen = False  # this run froze the collector's objects at its start (`_freeze`)
        self._identify: list[tuple[LocalRobot, float]] = []  # dead times left to `work_between`, since when
        self.arrivals = threading.Event()  # set by the drivers' readers on every SIP
        for robot in self.robots:
            robot.driver.arrivals = self.arrivals

    @property
    def min_separation(self) -> float:
        return self.snapshots.min_separation

    @property
    def sensed(self) -> Sensed | None:
        """The tick sensed and not yet acted on (None once `act` has finished it)."""
        return self._sensed

    @property
    def done(self) -> bool:
        """Every configured step has been taken: the last one sensed and acted on."""
        return self.step >= self.config.steps and self._sensed is None

    # -- the one episode driver ------------------------------------------------------------------------

    def run(self) -> RunResult:
        """Run to the configured number of steps or to the first stop; always halts every robot."""
        reason: str = COMPLETED
        try:
            self.start()
            self.sense()
            while not (stop := self.advance()) and not self.done:
                pass
            reason = stop or COMPLETED
        except BaseException as exc:  # every way out stops the robots first, then it goes on up
            reason = reason_of(exc)
            raise
        finally:
            self.close(reason)
        assert self.result is not None
        return self.result

    def advance(self, actions: np.ndarray | None = None, share: Mapping[str, LearnerSays] | None = None,
                stop_if: Callable[[], str | None] | None = None) -> str | None:
        """The step every driver of the loop takes (`run`, the RL environment, the drive to the starts): finish
        the sensed tick (`actions` in place of the policy's, `share` for the other agents), and unless it
        stopped (the loop's checks, or the caller's `stop_if` after the tick's row) or was the last step, go to
        the next tick and sense it. Returns why the run must stop, or None."""
        reason = self.act(actions, share) or (stop_if() if stop_if is not None else None)
        if not reason and self.step < self.config.steps:
            self.wait()
            self.sense()
        return reason

    # -- the steps ------------------------------------------------------------------------------------

    def start(self) -> None:
        """Every filter starts from a real SIP, not from a guess; every peer has been heard from; t = 0.

        Alone, t = 0, and so every tick's start, is put in the SIP cycle (`schedule.tick_phase`). An agent
        starts as the others leave the barrier, so that the team's ticks stay in step (a turn follows its SIP
        all the same)."""
        self._mark(FIRST_READ)
        timeout = 2.0
        end = self.clock.now() + timeout
        while True:
            self.read_all()
            missing = [r.name for r in self.robots if not r.started]
            if not missing:
                break
            if self.clock.now() >= end:
                raise LinkFault(f"no SIP from {', '.join(missing)} within {timeout:g} s of connecting")
            self.clock.sleep(0.01)
        if not self.clock.simulated and not self._frozen:  # shorter pauses in the run; let go at its close
            _freeze()
            self._frozen = True
        chained = self.schedule.chained
        if self.agents.alone:
            self.clock.sleep(tick_phase(self.robots, self.clock.now(), self.config.dt, chained) - self.clock.now())
            self.read_all()
        else:  # the other agents leave the barrier with us: our ticks stay in step with theirs
            self.agents.wait_for_peers(self.robots, self.read_all, self.clock, self.config.dt,
                                       self.config.agents.start_timeout)
        if chained:  # every robot's first turn waits for a SIP of the run
            for robot in self.robots:
                robot.skip_sip()
        self.t0 = self.schedule.deadline = self.clock.now()
        self.recorder.start()
        self._mark(RUN_START)

    def sense(self) -> Sensed:
        """The next tick up to its decision: fresh SIPs, the team as it will be when the tick's command acts,
        and the controller's step on it (its errors; its policy's commands unless `act` is given others)."""
        self.step = k = self.step + 1
        self.read_all()
        now = self.clock.now()
        t = (k - 1) * self.config.dt if self.clock.simulated else now - self.t0
        self.view(now)
        due = [r for i, r in enumerate(self.robots) if r.identify_due(k, i)]
        if self.schedule.chained and not self.clock.simulated:  # in the gaps between SIPs (`work_between`)
            waiting = {r for r, _ in self._identify}
            self._identify += [(r, now) for r in due if r not in waiting]
        else:
            for r in due:
                r.reidentify()
        plans = tuple(m.plan(now) for m in self.team)
        ahead, controller = [m.ahead for m in self.team], self.controller  # as they are now: the step may come later
        robots = tuple(m.snapshot(now) for m in self.team)
        self._sensed = Sensed(k, t, now, plans, robots, lambda: step_planned(controller, t, now, plans, ahead))
        return self._sensed

    def act(self, actions: np.ndarray | None = None, share: Mapping[str, LearnerSays] | None = None) -> str | None:
        """Finish the sensed tick by the schedule: each robot's command from `actions` (N, 2), the u_i of eq. 22
        (the controller must be a `FormationController`; one decision a tick), or from the controller's policy
        when None; the checks; the commands out (or every robot stopped); the other agents told (`share`: what
        a local robot's message adds, by name); the snapshot to every listener. Returns why the run must stop,
        or None."""
        sensed = self._sensed
        assert sensed is not None, "act() before sense()"
        self._sensed = None
        return self.schedule.finish(self, sensed, actions, share)

    def wait(self) -> None:
        """To the next tick's start, by the schedule."""
        self.schedule.between(self)

    def sense_after(self, stopped: bool) -> Sensed:
        """The tick after the last one acted on, sensed but never acted on nor recorded (the step count stays):
        where the last commands led, a learner's terminal observation. Robots still under command are waited
        for and read as at any tick; after a stop (their ports may be closed already) each is taken standing
        where it was viewed at the stop (the stop in force), at the next tick's start."""
        k = self.step
        try:
            if not stopped:
                self.wait()
                return self.sense()
            now = self.schedule.deadline + self.config.dt
            t = k * self.config.dt if self.clock.simulated else now - self.t0
            self.agents.hear()
            plans = tuple(Plan(now, m.state.pose, (0.0, 0.0)) if isinstance(m, LocalRobot) else m.plan(now)
                          for m in self.team)
            control = step_planned(self.controller, t, now, plans, [m.ahead for m in self.team])
            robots = self.last_tick.robots if self.last_tick is not None else ()
            return Sensed(k + 1, t, now, plans, robots, lambda: control)
        finally:
            self.step, self._sensed = k, None

    def close(self, reason: str, release: bool = True) -> RunResult:
        """Every robot stopped (the first cause wins over how the loop ended), the other agents told, the ports
        let go, every listener closed. Idempotent: the first close's result stands.

        `release=False` ends one episode of a session whose robots go on (a learning session on a simulator or
        real robots): unless the supervisor stopped them for good already, each robot is only commanded to
        stand (VEL 0, RVEL 0) and stays connected and enabled for the next episode's run."""
        if self.result is not None:
            return self.result
        try:
            return self._close(reason, release)
        finally:
            if self._frozen:
                self._frozen = False
                _unfreeze()

    def _close(self, reason: str, release: bool) -> RunResult:
        with uninterrupted():  # a second signal must not cut the stop or the records short
            stand = not release and not self.supervisor.halted
            if stand:
                try:
                    for robot in self.robots:
                        robot.stand()
                except Exception:  # a robot that cannot be told to stand is stopped for good
                    stand = False
            if not stand:
                self.supervisor.halt(reason, self.clock.now(), close=False)  # every robot's stop goes out first,
            why = self.supervisor.reason or reason
            self.agents.announce_stop(self.robots, self.step + 1, self._t(), self.clock.now(), why)  # then the others,
            if not stand:
                self.supervisor.halt(why)  # then the ports are let go
            final = Snapshots.final(self.last_tick, why)
            self.result = RunResult(stop_reason=why, steps=self.step, summary=self.recorder.summary,
                                    run_dir=self.recorder.out_dir, last_tick=final, completed=reason == COMPLETED,
                                    halted_at=self.supervisor.halted_at)
            self._close_listeners(final, why)
            self.result.summary = self.recorder.summary
        return self.result

    # -- what a schedule asks of the loop --------------------------------------------------------------

    def view(self, now: float, carry: bool = True) -> None:
        """The team as of `now`: the other agents' latest messages heard, every member's state predicted to it
        (`carry` False: the local robots' filters not carried there, `LocalRobot.view`)."""
        self.agents.hear()
        for member in self.team:
            member.view(now, carry)

    def check(self, now: float, new: Mapping[int, tuple[float, float]]) -> str | None:
        """The supervisor's checks on the team as viewed last, with the commands in force but for the `new`
        ones (by row); the first agent through the schedule ends the team's run for all."""
        commands = [new.get(i) or m.in_force for i, m in enumerate(self.team)]
        reason = self.supervisor.check([m.check(now) for m in self.team], [c[0] for c in commands],
                                       [c[1] for c in commands])
        if not reason and self.agents.completed():
            reason = COMPLETED
        return reason

    def halt(self, reason: str, now: float) -> None:
        """Stop our robots now; close their ports only after the other agents are told (`close`). Another
        agent's completion, or its episode's end by the environment's bounds, is no stop of ours: the robots only
        stand (VEL 0, RVEL 0), latched by nothing, so that a session's next episode goes on with them
        (`close(release=False)`); a run closes them anyway. A kind the loop was told ends an episode only
        (`episode_stops`: a persistent session's safety distance, ours or an agent's) pauses them."""
        kind = kind_of(reason)
        if kind in STANDING_ENDS:
            for robot in self.robots:
                robot.stand()
        elif kind in self.episode_stops:  # a learning session's episode ends; the session goes on
            self.supervisor.pause(reason, now)
        else:
            self.supervisor.halt(reason, now, close=self.agents.alone)

    def record(self, sensed: Sensed, control: ControlStep, reason: str | None) -> None:
        """The tick's snapshot, with the commands it gave and each robot's |e_i|, to every listener."""
        errors = np.asarray(control.errors if control.errors is not None else np.zeros((len(self.team), 4)))
        # |e_i| as np.linalg.norm forms it (the root of e_i . e_i), without its dispatch
        commanded = [m.commanded(r, bool(reason), math.sqrt(errors[i].dot(errors[i])) if errors.size else 0.0)
                     for i, (m, r) in enumerate(zip(self.team, sensed.robots, strict=True))]
        tick = self._snapshot(sensed, commanded, control, reason)
        for listener in self.listeners:
            listener.on_tick(tick)
        self.last_tick = tick

    def read_all(self) -> None:
        for robot in self.robots:
            state = robot.read()
            if state is not None and not state.accepted:
                self._event(self._t(), "gate", f"{robot.name}: odometry jump rejected")

    def work_between(self, sensed: Sensed, room: float) -> None:
        """What the tick's start left to the gaps between SIPs (each robot on its own SIP), while no local robot's
        SIP is due within `room` s: the tick's own controller step (its record's errors; formed at the tick's end
        if no gap came), then, in real time, the dead-time identifications one after the other, or at once for
        one left waiting a whole tick (no gap was that long): a few ms each (more on a busy machine), which at
        the tick's start held up the SIPs that came just after it (16 robots: two a tick, the slowest turns)."""
        if not sensed.formed and self._room(room):
            sensed.form()
        while self._identify:
            robot, since = self._identify[0]
            if not self._room(room) and self.clock.now() - since < self.config.dt:
                return
            self._identify.pop(0)
            robot.reidentify()

    def _room(self, room: float) -> bool:
        """Whether no local robot's SIP is due within `room` s."""
        now = self.clock.now()
        return min(next_due(r, now) for r in self.robots) - now >= room

    def missed(self, late: float) -> None:
        """The tick ended `late` s past its deadline: counted, and said."""
        self.deadline_misses += 1
        self._event(self._t(), "deadline", f"tick {self.step} ended {late:.4f} s late")

    # -- inside -----------------------------------------------------------------------------------------

    def _snapshot(self, sensed: Sensed, commanded: Sequence[RobotSnapshot], control: ControlStep,
                  reason: str | None) -> TickSnapshot:
        return self.snapshots.of(sensed.step, sensed.t, sensed.robots, commanded, control, reason, self.deadline_misses)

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
        return max(self.clock.now() - self.t0, 0.0) if self.t0 else 0.0

    def _mark(self, text: str) -> None:
        for capture in self.captures:
            capture.mark(text)
