"""The fixed-rate run loop of the formation experiment.

Each tick: latest SIP of every robot -> odometry filter -> the consensus controller (e_i, the learned
policy, eq. 22) -> the supervisor's checks -> the driver's clamp -> VEL/RVEL out; then one frozen
snapshot goes to every listener (`p3dx_hil.listener`: the recorder first, then the telemetry and
any sink of the caller's). On a `SimClock` (`fast`) the loop sleeps on the
simulated clock, which steps the embedded emulators, so the whole chain runs in lock-step.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from controllers.deployment import Control, ControlStep, Plan, plan, step_planned
from controllers.latency import Accelerations, CommandLog, DeadTimeEstimator
from drivers.capture import FIRST_READ, RUN_START, WireCapture, capturing
from drivers.clock import Clock
from drivers.errors import LinkError, LinkFault, P3dxError
from drivers.health import LinkState
from drivers.link import is_url, open_link
from drivers.robot import LinkHealth, Opener, P3dx, Sample, Truth
from p3dx_hil.estimation import FilteredState, OdometryFilter, filter_noise
from p3dx_hil.listener import Listener
from p3dx_hil.recording import RunRecorder
from p3dx_hil.runconfig import RunConfig
from p3dx_hil.snapshot import RobotSnapshot, TickSnapshot, separation_measures
from p3dx_hil.supervisor import Check, Supervisor, uninterrupted
from p3dx_hil.transport import AgentMessage, Received, Transport

WIRE_SUFFIX = ".wire.jsonl"  # <robot>.wire.jsonl: a link's raw bytes in the run folder
COMPLETED = "completed"  # how a run that did all its steps ends; an agent's peers end theirs with it


class Terminated(Exception):
    """SIGTERM arrived (raised in the main thread by the signal handler)."""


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
class _Robot:
    name: str
    driver: P3dx
    filter: OdometryFilter
    dead_time: DeadTimeEstimator  # its estimate is fixed when the config gives `dead_time`
    identify: bool = True  # re-identify the dead time from the robot's answers
    seq: int = -1
    state: FilteredState | None = None
    last: Sample | None = None  # the SIP before the latest, and how far and fast odometry went since:
    moved: tuple[float, float] = (0.0, 0.0)  # (m, s) for the supervisor's check of impossible motion
    v_cmd: float = 0.0
    omega_cmd: float = 0.0
    commands: CommandLog = field(default_factory=CommandLog)


# ticks between re-identifications of a robot's dead time (a few ms each): often until it has held for
# a few windows, then rarely (a robot's lag does not change; a reconnect or another robot could)
IDENTIFY_EVERY, IDENTIFY_SETTLED = 10, 50
DEAD_TIME_PRIOR = 0.15  # s, until the first informative window: the middle of the 0-0.3 s a P3-DX may show


def _dead_time_estimator(config: RunConfig, driver: P3dx) -> DeadTimeEstimator:
    """The robot's dead time: the config's, or identified online with its own CONFIG accelerations."""
    c = driver.config
    acc = Accelerations() if c is None or not c.trans_accel else Accelerations(
        c.trans_accel / 1000.0, (c.trans_decel or c.trans_accel) / 1000.0,
        math.radians(c.rot_accel or 100), math.radians(c.rot_decel or c.rot_accel or 100))
    prior = DEAD_TIME_PRIOR if config.dead_time is None else config.dead_time
    return DeadTimeEstimator(prior, acc, lever=config.look_ahead)


@dataclass(frozen=True)
class RobotState:
    """Where a robot is and how fast it goes, as the loop uses it: a local robot's filtered estimate or
    what a peer's agent said (on the wire a list of five, `AgentMessage.state`)."""

    x: float
    y: float
    theta: float
    v: float
    omega: float

    @classmethod
    def of(cls, s: FilteredState) -> "RobotState":
        return cls(s.x, s.y, s.theta, s.v, s.omega)

    @classmethod
    def from_wire(cls, state: Sequence[float]) -> "RobotState":
        x, y, theta, v, omega = (float(c) for c in state)
        return cls(x, y, theta, v, omega)

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.theta)

    @property
    def velocity(self) -> tuple[float, float]:
        return (self.v, self.omega)

    def wire(self) -> tuple[float, float, float, float, float]:
        return (self.x, self.y, self.theta, self.v, self.omega)


@dataclass(frozen=True)
class _Member:
    """One robot of the team as a tick sees it: a local one (its driver and filter) or a peer (its message)."""

    name: str
    state: RobotState
    check: Check
    local: _Robot | None = None
    health: LinkHealth | None = None  # a local robot's link
    received: Received | None = None  # a peer's latest message


class Experiment:
    """One run: robots already connected, a controller, a clock, the recorder and other listeners.

    The recorder is the first listener and the run's own record (`RunResult.summary`, `run_dir`); every
    listener hears each tick, each event and the close, in order.

    With `peers`, this is one agent of several: it drives only the robots named in `local` (their
    drivers, in that order) and hears the others' states through the transport; it stops when any of
    them stops or falls silent for `peer_timeout`, and tells them when it stops.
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
    ) -> None:
        self.config, self.controller, self.clock = config, controller, clock
        self.captures = tuple(captures)  # marked where the filters start and at t = 0, for `p3dx-hil replay`
        self.recorder, self.phase_of = recorder, phase_of
        self.listeners: tuple[Listener, ...] = (recorder, *listeners)
        self.peers, self.policy, self.peer_timeout = peers, policy, config.agents.peer_timeout
        noise = filter_noise(config)
        self.names = [rc.name for rc in config.robots]
        local_names = list(local) if local is not None else self.names
        self.robots = [_Robot(name, d, OdometryFilter(noise), _dead_time_estimator(config, d), config.dead_time is None)
                       for name, d in zip(local_names, drivers, strict=True)]
        self._local = {r.name: r for r in self.robots}
        self._announced = False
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
        self._t0 = 0.0

    # -- the loop ---------------------------------------------------------------------------------

    def run(self) -> RunResult:
        """Run to the configured number of steps or to the first stop; always halts every robot."""
        reason = COMPLETED
        try:
            self._wait_first_sips()
            self._t0 = self.clock.now()
            self.recorder.start()
            self._mark(RUN_START)
            deadline = self._t0
            for k in range(1, self.config.steps + 1):
                self.step = k
                reason_now = self._tick(k)
                if reason_now:
                    reason = reason_now
                    break
                deadline += self.config.dt
                deadline = self._sleep_until(deadline)
        except KeyboardInterrupt:
            reason = "interrupted (Ctrl-C)"
            raise
        except Terminated:
            reason = "terminated (SIGTERM)"
            raise
        except BaseException as exc:  # noqa: BLE001 - every way out stops the robots first
            reason = f"exception: {type(exc).__name__}: {exc}"
            raise
        finally:
            with uninterrupted():  # a second Ctrl-C must not cut the stop or the records short
                self.supervisor.halt(reason, self.clock.now(), close=False)  # every robot's stop goes out first,
                why = self.supervisor.reason or reason  # (the first cause wins over how the loop ended)
                self._announce_stop(why)  # then the other agents hear of it,
                self.supervisor.halt(why)  # then the ports are let go
                final = self._final_tick(why)
                self._close_listeners(final, why)
            self.result = RunResult(
                stop_reason=why,
                steps=self.step,
                summary=self.recorder.summary,
                run_dir=self.recorder.out_dir,
                last_tick=final,
                completed=reason == COMPLETED,
                halted_at=self.supervisor.halted_at,
            )
        return self.result

    def _close_listeners(self, final: TickSnapshot | None, why: str) -> None:
        """Close every listener, also after one fails to close; then raise the first failure."""
        failure: BaseException | None = None
        for listener in self.listeners:
            try:
                listener.close(final, why)
            except BaseException as exc:  # noqa: BLE001 - the others still close
                failure = failure or exc
        if failure is not None:
            raise failure

    def _event(self, t: float, kind: str, text: str) -> None:
        for listener in self.listeners:
            listener.on_event(t, kind, text)

    def _t(self) -> float:
        return max(self.clock.now() - self._t0, 0.0) if self._t0 else 0.0

    def _sleep_until(self, deadline: float) -> float:
        now = self.clock.now()
        if now > deadline:
            # a missed deadline: count it and re-anchor rather than firing a burst of late ticks
            self.deadline_misses += 1
            self._event(self._t(), "deadline", f"tick {self.step} ended {now - deadline:.4f} s late")
            return now
        self.clock.sleep(deadline - now)
        return deadline

    def _wait_first_sips(self, timeout: float = 2.0) -> None:
        """Every filter starts from a real SIP, not from a guess; every peer has been heard from."""
        self._mark(FIRST_READ)
        end = self.clock.now() + timeout
        while True:
            self._read_all()
            if all(r.state is not None for r in self.robots):
                break
            missing = [r.name for r in self.robots if r.state is None]
            if self.clock.now() >= end:
                raise LinkFault(f"no SIP from {', '.join(missing)} within {timeout:g} s of connecting")
            self.clock.sleep(0.01)
        if self.peers is None:
            return
        end = self.clock.now() + self.config.agents.start_timeout
        while True:  # say where our robots are until every other robot's agent has said so too
            self._read_all()
            now = self.clock.now()
            for r in self.robots:
                assert r.state is not None
                self.peers.publish(self._message(r, 0, 0.0, RobotState.of(r.filter.predict(now))))
            missing = [n for n in self.names if n not in self._local and n not in self.peers.latest()]
            if not missing:
                return
            if now >= end:
                raise LinkFault(f"no agent of {', '.join(missing)} heard within {self.config.agents.start_timeout:g} s")
            self.clock.sleep(self.config.dt)  # at the run's rate, as every later message

    def _mark(self, text: str) -> None:
        for capture in self.captures:
            capture.mark(text)

    def _read_all(self) -> None:
        for robot in self.robots:
            driver = robot.driver
            if not driver.threaded:
                driver.poll()
            sample = driver.latest
            if sample is not None and sample.seq != robot.seq:
                robot.seq = sample.seq
                if robot.last is not None:
                    a, b = robot.last.odometry, sample.odometry
                    robot.moved = (math.hypot(b.x - a.x, b.y - a.y), sample.received_at - robot.last.received_at)
                robot.last = sample
                robot.state = robot.filter.update(sample.odometry, sample.received_at)
                robot.dead_time.add_measurement(sample.received_at, sample.odometry.v, sample.odometry.omega)
                if not robot.state.accepted:
                    self._event(self._t(), "gate", f"{robot.name}: odometry jump rejected")

    def _tick(self, k: int) -> str | None:
        self._read_all()
        now = self.clock.now()
        t = (k - 1) * self.config.dt if self.clock.simulated else now - self._t0
        heard = self.peers.latest() if self.peers is not None else {}
        team = [self._member(name, now, heard) for name in self.names]
        for i, r in enumerate(self.robots):  # staggered: one robot's identification costs a few ms
            every = IDENTIFY_SETTLED if r.dead_time.settled >= 3 else IDENTIFY_EVERY
            if r.identify and (k + i) % every == 0:
                r.dead_time.update(r.commands)
        plans = [self._plan(m, now) for m in team]
        ahead = [m.local.dead_time.estimate if m.local is not None else None for m in team]
        control = step_planned(self.controller, t, now, plans, ahead)
        v, omega = np.asarray(control.v, float), np.asarray(control.omega, float)
        reason = self.supervisor.check([m.check for m in team], v.tolist(), omega.tolist())
        if not reason and any(m.received and m.received.message.stop == COMPLETED for m in team):
            reason = COMPLETED  # the first agent through the schedule ends the team's run for all
        if reason:  # stop our robots now; close their ports only after the other agents are told
            self.supervisor.halt(reason, now, close=self.peers is None)
        else:
            for m, vi, wi in zip(team, v, omega, strict=True):
                if m.local is not None:
                    m.local.v_cmd, m.local.omega_cmd = m.local.driver.set_velocity(float(vi), float(wi))
                    m.local.commands.add(now, m.local.v_cmd, m.local.omega_cmd)
        if self.peers is not None:
            for i, m in enumerate(team):
                if m.local is not None:
                    self.peers.publish(self._message(
                        m.local, k, t, m.state, _row(control.errors, i), _row(control.actions, i), reason, plans[i], now))
            self._announced = bool(reason)
        tick = self._snapshot(k, t, team, control, now, reason)
        for listener in self.listeners:
            listener.on_tick(tick)
        self.last_tick = tick
        return reason

    def _plan(self, m: _Member, now: float) -> Plan:
        """Where robot `m` will be when the command of this tick takes effect (its dead time from now)."""
        robot = m.local
        if robot is None:  # a peer: its agent planned it; its message left about when it came
            assert m.received is not None
            msg = m.received.message
            if msg.planned is None:  # an older agent: its filtered state, as it was
                return Plan(m.received.at, m.state.pose, m.state.velocity)
            return Plan(m.received.at + msg.ahead, msg.planned, msg.command)
        s = robot.state
        assert s is not None
        return plan((s.x, s.y, s.theta), s.t, (s.v, s.omega), now, robot.commands, robot.dead_time.estimate)

    def _member(self, name: str, now: float, heard: dict[str, Received]) -> _Member:
        robot = self._local.get(name)
        if robot is not None:
            s = robot.filter.predict(now)  # every filter has a SIP: _wait_first_sips
            health, sip = robot.driver.health, robot.last.sip if robot.last is not None else None
            check = Check(name, s.x, s.y, robot.driver.stale, health.fault, s.v * math.cos(s.theta), s.v * math.sin(s.theta),
                          stall_bits=sip.wheel_stall if sip else 0, battery_v=sip.battery_volts if sip else math.nan,
                          moved=robot.moved[0], moved_dt=robot.moved[1])
            return _Member(name, RobotState.of(s), check, local=robot, health=health)
        received = heard[name]  # every peer has been heard: _wait_first_sips
        message = received.message
        state = RobotState.from_wire(message.state)
        stopped = message.stop if message.stop != COMPLETED else None  # a completed run ends ours: _tick
        if not stopped and message.policy != self.policy:  # consensus means one policy for all
            stopped = f"it runs another policy ({message.policy or 'none'}; this agent: {self.policy or 'none'})"
        check = Check(name, state.x, state.y, now - received.at > self.peer_timeout, None,
                      state.v * math.cos(state.theta), state.v * math.sin(state.theta),
                      stopped=stopped, stale_why=f"no message from its agent in {self.peer_timeout:g} s")
        return _Member(name, state, check, received=received)

    def _message(self, robot: _Robot, seq: int, t: float, state: RobotState, error: Any = None,
                 action: Any = None, stop: str | None = None, plan: Plan | None = None,
                 now: float = 0.0) -> AgentMessage:
        """`plan`: where the robot will be when this tick's command acts (its new velocity is `command`)."""
        sample = robot.driver.latest
        return AgentMessage(
            robot=robot.name, seq=seq, t=t, state=state.wire(),
            command=(robot.v_cmd, robot.omega_cmd) if not stop else (0.0, 0.0),
            error=_floats(error, 4), action=_floats(action, 2),
            policy=self.policy, enabled=bool(sample and sample.sip.motors_enabled), stop=stop,
            ahead=plan.at - now if plan is not None else 0.0, planned=plan.pose if plan is not None else None,
            truth=_true_pose(robot.driver.truth),
        )

    def _announce_stop(self, why: str) -> None:
        """Tell the other agents, once, that this one has stopped its robots (they stop theirs)."""
        if self.peers is None or self._announced:
            return
        self._announced = True
        now = self.clock.now()
        for robot in self.robots:
            if robot.state is not None:
                try:
                    self.peers.publish(self._message(robot, self.step + 1, self._t(), RobotState.of(robot.filter.predict(now)),
                                                     stop=why))
                except Exception:  # noqa: BLE001 - the robots are stopped already; a dead transport must not mask why
                    pass

    # -- snapshots --------------------------------------------------------------------------------

    def _snapshot(self, k: int, t: float, team: Sequence[_Member], control: ControlStep, now: float,
                  reason: str | None) -> TickSnapshot:
        positions = [(m.state.x, m.state.y) for m in team]
        measures = separation_measures(positions, self.offsets, _pairs(control.adjacency))
        self.min_separation = min(self.min_separation, measures.min_separation)
        errors = np.asarray(control.errors if control.errors is not None else np.zeros((len(team), 4)))
        truths = [m.local.driver.truth if m.local is not None else None for m in team]
        true_poses = [_true_pose(tr) if m.local is not None else m.received.message.truth  # type: ignore[union-attr]
                      for m, tr in zip(team, truths, strict=True)]
        true = None
        if all(p is not None for p in true_poses):  # every robot's truth: a local simulator's, a peer's message
            true = separation_measures([p[:2] for p in true_poses], self.offsets,  # type: ignore[index]
                                       _pairs(control.adjacency))
        robots = []
        for i, m in enumerate(team):
            s = m.state
            e_norm = float(np.linalg.norm(errors[i])) if errors.size else 0.0
            if m.local is not None:
                robot, h = m.local, m.health
                assert h is not None
                sample = robot.driver.latest
                sip = sample.sip if sample is not None else None
                robots.append(RobotSnapshot(
                    name=m.name, x=s.x, y=s.y, theta=s.theta, v=s.v, omega=s.omega,
                    v_cmd=robot.v_cmd if not reason else 0.0,
                    omega_cmd=robot.omega_cmd if not reason else 0.0,
                    battery_v=sip.battery_volts if sip else math.nan,
                    motors_enabled=bool(sip and sip.motors_enabled),
                    sip_rate_hz=h.sip_rate_hz, sips_received=h.sips, checksum_errors=h.checksum_errors,
                    dropped_bytes=h.dropped_bytes, e_norm=e_norm,
                    sip_age_s=h.last_sip_age if h.last_sip_age is not None else math.inf,
                    dead_time=robot.dead_time.estimate, link=h.state, **_truth_fields(truths[i]),
                ))
            else:  # a peer: what its agent said, and how fresh that is ("sips" are its messages)
                assert m.received is not None
                msg = m.received.message
                robots.append(RobotSnapshot(
                    name=m.name, x=s.x, y=s.y, theta=s.theta, v=s.v, omega=s.omega,
                    v_cmd=msg.command[0], omega_cmd=msg.command[1], battery_v=math.nan,
                    motors_enabled=msg.enabled, sip_rate_hz=m.received.rate_hz, sips_received=m.received.count,
                    checksum_errors=0, dropped_bytes=0, sip_age_s=now - m.received.at, e_norm=e_norm,
                    dead_time=msg.ahead,
                    link=LinkState.CLOSED if msg.stop else (LinkState.STALE if m.check.stale else LinkState.OK),
                    **({} if msg.truth is None else dict(zip(("true_x", "true_y", "true_theta"), msg.truth, strict=True))),
                ))
        ref = control.reference
        q0 = (float(ref[0][0]), float(ref[0][1])) if ref is not None else (math.nan, math.nan)
        p0 = np.asarray(ref[1]).reshape(-1)[:2] if ref is not None else None
        path_heading = math.atan2(p0[1], p0[0]) if p0 is not None and np.hypot(*p0) > 1e-6 else math.nan
        return TickSnapshot(
            step=k, steps_total=self.config.steps, t=t, robots=tuple(robots), reference=q0,
            phase=self.phase_of(t), separation=measures.separation, min_separation=measures.min_separation,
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


def _floats(values: Any, n: int) -> Any:
    """`n` floats of `values` (an array row) as the message's tuple; zeros when there are none."""
    return tuple(float(c) for c in values) if values is not None else (0.0,) * n


def _true_pose(truth: Truth | None) -> tuple[float, float, float] | None:
    return None if truth is None else (truth.x, truth.y, truth.theta)


def _truth_fields(truth: Truth | None) -> dict[str, float]:
    if truth is None:
        return {}
    return {"true_x": truth.x, "true_y": truth.y, "true_theta": truth.theta, "drift": truth.drift}


def _row(values: np.ndarray | None, i: int) -> np.ndarray | None:
    """Robot i's row of a per-robot array of the control step (None: the controller has none)."""
    return None if values is None else np.asarray(values)[i]


def _pairs(adjacency: Any) -> list[tuple[int, int]] | None:
    if adjacency is None:
        return None
    a = np.asarray(adjacency)
    pairs = [(i, j) for i in range(len(a)) for j in range(i + 1, len(a)) if a[i, j]]
    return pairs or None


# -- one whole run: emulators, drivers, controller, recorder, listeners -------------------------


def build_controller(config: RunConfig) -> tuple[Control, Callable[[float], str]]:
    """The deployed consensus controller of the config's pretrained actor, with the run's own formation."""
    from controllers.deployment import FormationController
    from controllers.formation import Formation
    from controllers.pretrained import load_pretrained

    actor = load_pretrained(config.controller)
    scenario = actor.scenario
    formation = Formation(
        offsets=tuple(r.offset for r in config.robots),
        pinning=tuple(1.0 if r.pinned else 0.0 for r in config.robots),
        comm_range=scenario.formation.comm_range,
    )
    reference = scenario.reference()
    controller = FormationController(formation, reference, actor.policy(), lookahead=config.look_ahead, dt=config.dt)
    return controller, reference.phase


def policy_fingerprint(controller: Control) -> str:
    """What every agent of a formation must run alike: the shared gains and the look-ahead."""
    policy, lookahead = getattr(controller, "policy", None), getattr(controller, "lookahead", None)
    if policy is None:
        return ""
    return f"{policy.fingerprint} l={lookahead:g}"


def preflight(config: RunConfig, only: Sequence[str] | None = None) -> None:
    """Refuse a device path that does not exist before any robot is touched (of the robots in `only`:
    an agent's config names the other laptops' ports too)."""
    for i, rc in enumerate(config.robots):
        if only is not None and rc.name not in only:
            continue
        if not rc.embedded and not is_url(rc.port) and not os.path.exists(rc.port):
            raise LinkError(f"{config.source}: robots[{i}].port: no such port {rc.port} "
                            "(is the robot's USB-serial adapter plugged in? see `p3dx-hil ports`)")


def connect_robots(
    config: RunConfig, urls: dict[str, str], clock: Clock, recorder: RunRecorder, only: Sequence[str] | None = None,
    openers: dict[str, Opener] | None = None,
) -> list[P3dx]:
    """Connect every robot of the config (of those in `only`) in order; on any failure close those connected.
    `openers` (by robot name) open a robot's link another way, e.g. captured (`drivers.capture.capturing`)."""
    drivers: list[P3dx] = []
    try:
        for i, rc in enumerate(config.robots):  # noqa: B007 - i names the failing robot in the except below
            if only is not None and rc.name not in only:
                continue
            driver = P3dx(
                urls.get(rc.name, rc.port), baud=rc.baud, clock=clock, v_max=config.limits.v_max,
                w_max=config.limits.w_max, stale_after=config.stale_after, hostbaud=rc.hostbaud, sonar=rc.sonar,
                start_pose=rc.start_pose, subclass=rc.subclass, name=rc.name,
                simulator=rc.simulator, opener=(openers or {}).get(rc.name, open_link),
            )
            drivers.append(driver)
            identity = driver.connect()
            recorder.event(0.0, "connect",
                           f"{rc.name}: {identity.name} ({identity.robot_class} {identity.subclass}) on {driver.url}"
                           + (f"; a simulator: placed at {list(rc.start_pose)}, true pose requested" if driver.simulator else ""))
    except BaseException as exc:
        with uninterrupted():  # every robot connected so far gets its stop before any port is closed
            Supervisor(drivers, config.safety_distance).halt("connect failed")
        if isinstance(exc, P3dxError):  # robot i's: say where in the config it is
            raise type(exc)(f"{config.source}: robots[{i}].port: {exc}") from exc
        raise
    return drivers


def _no_phase(t: float) -> str:
    return ""


def run_experiment(
    config: RunConfig,
    *,
    clock: Clock,
    run_dir: str | Path,
    listeners: Sequence[Listener] = (),
    controller: Control | None = None,
    faults: dict[str, Any] | None = None,
    on_start: Callable[[Experiment], None] | None = None,
    local: Sequence[str] | None = None,
    peers: Transport | None = None,
) -> tuple[RunResult, Any]:
    """Start the embedded robots, connect all robots, run, and take everything down on every path.

    With `peers` this is one agent: only the robots in `local` are started, connected and driven; the
    others' states come through the transport. `listeners` hear the run after its recorder (the
    telemetry, a sink of the caller's). Returns the result and the embedded fleet (already
    stopped; tests read its firmware logs).
    """
    from p3dx_hil.embedded import start_embedded

    preflight(config, only=local)
    run_dir = Path(run_dir)
    phase_of: Callable[[float], str] = _no_phase
    if controller is None:
        controller, phase_of = build_controller(config)
    names = [r.name for r in config.robots]
    with RunRecorder(run_dir, config.to_dict(), names, source=config.source, mcap=config.record.mcap,
                     settle_step=config.settle_step) as recorder:
        fleet = start_embedded(config, clock, faults, only=local)
        captures: dict[str, WireCapture] = {}
        try:
            urls = {n: r.url for n, r in fleet.robots.items()}
            for rc in config.robots:
                if (local is None or rc.name in local) and config.record.captures(rc):
                    captures[rc.name] = WireCapture(run_dir / f"{rc.name}{WIRE_SUFFIX}", clock, robot=rc.name,
                                                    url=urls.get(rc.name, rc.port))
            openers = {name: capturing(open_link, c) for name, c in captures.items()}
            drivers = connect_robots(config, urls, clock, recorder, only=local, openers=openers)
            experiment = Experiment(config, drivers, controller, clock, recorder, listeners, phase_of,
                                    peers=peers, local=local, policy=policy_fingerprint(controller),
                                    captures=list(captures.values()))
            if on_start is not None:
                on_start(experiment)
            result = experiment.run()
        finally:
            fleet.stop()
            for capture in captures.values():
                capture.close()
    return result, fleet
