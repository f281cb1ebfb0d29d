"""The robots of a formation as one tick of the loop sees them: members with one interface.

A `LocalRobot` is driven by this process (its driver, its tracker, its commands and dead time); a `Peer`
is another laptop's robot, heard through its agent's messages. The loop asks each member the same
things: where it is (`view`), where it will be when this tick's command acts (`plan`), what the safety
checks need (`check`), the command it is on (`in_force`, `clamped`) and what the records show (`snapshot`,
`commanded`); only a local robot is commanded, and the loop holds those apart (`Experiment.robots`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from controllers.deployment import Plan, plan
from controllers.latency import Accelerations, CommandLog, DeadTimeEstimator
from drivers.health import LinkState
from drivers.robot import P3dx, Truth
from p3dx_hil.agents.transport import AgentMessage, Received
from p3dx_hil.core.estimation import FilteredState, FilterNoise, OdometryFilter
from p3dx_hil.core.snapshot import RobotSnapshot
from p3dx_hil.core.stops import COMPLETED
from p3dx_hil.core.supervisor import Check
from p3dx_hil.core.tracking import RobotTracker

# ticks between re-identifications of a robot's dead time (a few ms each): often until it has held for
# a few windows, then rarely (a robot's lag does not change; a reconnect or another robot could)
IDENTIFY_EVERY, IDENTIFY_SETTLED = 10, 50
DEAD_TIME_PRIOR = 0.15  # s, until the first informative window: the middle of the 0-0.3 s a P3-DX may show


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
    def of(cls, s: FilteredState) -> RobotState:
        return cls(s.x, s.y, s.theta, s.v, s.omega)

    @classmethod
    def from_wire(cls, state: Sequence[float]) -> RobotState:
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


def true_pose(truth: Truth | None) -> tuple[float, float, float] | None:
    return None if truth is None else (truth.x, truth.y, truth.theta)


def dead_time_estimator(driver: P3dx, dead_time: float | None, look_ahead: float) -> DeadTimeEstimator:
    """The robot's dead time: the config's `dead_time` (s), or (None) identified online with its own CONFIG
    accelerations, for a controlled point `look_ahead` m ahead of the axle."""
    c = driver.config
    acc = Accelerations() if c is None or not c.trans_accel else Accelerations(
        c.trans_accel / 1000.0, (c.trans_decel or c.trans_accel) / 1000.0,
        math.radians(c.rot_accel or 100), math.radians(c.rot_decel or c.rot_accel or 100))
    prior = DEAD_TIME_PRIOR if dead_time is None else dead_time
    return DeadTimeEstimator(prior, acc, lever=look_ahead)


class LocalRobot:
    """A robot this process drives: its driver, the tracker of its SIPs, its commands and its dead time."""

    def __init__(self, name: str, driver: P3dx, noise: FilterNoise, dead_time: DeadTimeEstimator, identify: bool) -> None:
        self.name, self.driver, self.identify = name, driver, identify
        self.dead_time = dead_time  # its estimate is fixed when the config gives `dead_time`
        self.tracker = RobotTracker.of(name, noise, dead_time)
        self.commands = CommandLog()
        self.v_cmd = self.omega_cmd = 0.0
        self.clamped = False  # the clamp cut the last command
        self.state = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)  # set by `view`, before any use
        self.commanded_at = math.nan  # clock time of the last command,
        self.pose_stamp = math.nan  # the driver's stamp of the SIP it came from
        self._commanded_seq = -1  # and that SIP's sequence number

    @property
    def filter(self) -> OdometryFilter:
        return self.tracker.filter

    @property
    def started(self) -> bool:
        return self.tracker.state is not None

    @property
    def ahead(self) -> float:
        """The dead time the controller plans this robot's commands over."""
        return self.dead_time.estimate

    @property
    def truth(self) -> tuple[float, float, float] | None:
        return true_pose(self.driver.truth)

    @property
    def fresh(self) -> bool:
        """A SIP has come that no command was computed from yet."""
        return self.tracker.last is not None and self.tracker.last.seq != self._commanded_seq

    @property
    def sip_stamp(self) -> float:
        """The driver's stamp of the SIP taken last (-inf before any): how long its turn has waited."""
        return self.tracker.last.received_at if self.tracker.last is not None else -math.inf

    @property
    def sip_cycle(self) -> float:
        """Seconds between its SIPs, as its CONFIG says (100 ms unless set otherwise)."""
        c = self.driver.config
        return (c.sip_cycle_ms if c is not None and c.sip_cycle_ms else 100) / 1000.0

    def skip_sip(self) -> None:
        """Let no command come from the SIP taken last (the run's first command waits for a new one)."""
        if self.tracker.last is not None:
            self._commanded_seq = self.tracker.last.seq

    def read(self) -> FilteredState | None:
        """Take the driver's latest SIP into the filter; the new state, or None if no new SIP came."""
        if not self.driver.threaded:
            self.driver.poll()
        return self.tracker.update(self.driver.latest)

    def identify_due(self, k: int, i: int) -> bool:
        """Whether tick `k` re-identifies the dead time of this robot, row `i` of the local ones (staggered by
        `i`: each costs a few ms)."""
        every = IDENTIFY_SETTLED if self.dead_time.settled >= 3 else IDENTIFY_EVERY
        return self.identify and (k + i) % every == 0

    def reidentify(self) -> None:
        """Re-identify its dead time from the commands and the SIPs' response so far (a few ms)."""
        self.dead_time.update(self.commands)

    def view(self, now: float, carry: bool = True) -> RobotState:
        """Its state predicted to `now`: the filter carried there (a step the records keep), or (`carry` False:
        a turn's glance for the checks) the same estimate extrapolated, the filter left where it was."""
        if carry:
            self.state = RobotState.of(self.tracker.predict(now))  # every filter has a SIP: the loop's start
        else:
            self.state = RobotState(*self.filter.peek(now))
        return self.state

    def plan(self, now: float) -> Plan:
        """Where the robot will be when this tick's command takes effect (its dead time from now)."""
        s = self.tracker.state
        assert s is not None
        return plan((s.x, s.y, s.theta), s.t, (s.v, s.omega), now, self.commands, self.dead_time.estimate)

    def check(self, now: float) -> Check:
        s, last = self.state, self.tracker.last
        sip = last.sip if last is not None else None
        return Check(self.name, s.x, s.y, self.driver.stale, self.driver.fault_text, s.v * math.cos(s.theta),
                     s.v * math.sin(s.theta), stall_bits=sip.wheel_stall if sip else 0,
                     battery_v=sip.battery_volts if sip else math.nan, moved=self.tracker.moved[0],
                     moved_dt=self.tracker.moved[1])

    def command(self, v: float, omega: float, now: float) -> None:
        """Through the driver's clamp; what was sent is what the plan and the records use, and whether the
        clamp cut it (a learner does not learn from such a tick: the robot does not move as asked)."""
        options = self.driver.options
        self.clamped = not (abs(v) <= options.v_max and abs(omega) <= options.w_max)
        self.v_cmd, self.omega_cmd = self.driver.set_velocity(v, omega)
        self.commands.add(now, self.v_cmd, self.omega_cmd)
        last = self.tracker.last
        if last is not None:
            self.commanded_at, self.pose_stamp, self._commanded_seq = now, last.received_at, last.seq

    def stand(self) -> None:
        """Command it to stand (VEL 0, RVEL 0), on the same link, enabled: not a stop for good."""
        self.driver.stop()
        self.v_cmd = self.omega_cmd = 0.0

    @property
    def in_force(self) -> tuple[float, float]:
        """The command it is on: the last one sent."""
        return (self.v_cmd, self.omega_cmd)

    def commanded(self, sensed: RobotSnapshot, stopped: bool, e_norm: float) -> RobotSnapshot:
        """Its record of the tick as sensed, with the command the tick gave it (zero if the tick stopped it) and
        its |e_i|."""
        v, omega = (0.0, 0.0) if stopped else (self.v_cmd, self.omega_cmd)
        return sensed.with_command(v, omega, self.pose_age, e_norm)

    @property
    def pose_age(self) -> float:
        """How old, when its last command was computed, the pose it came from was (s)."""
        return self.commanded_at - self.pose_stamp

    def snapshot(self, now: float) -> RobotSnapshot:
        """As it is viewed now, on the command in force (the loop puts in the tick's and |e_i|, `commanded`), with
        the filter's steps since the last snapshot (the loop takes one a tick)."""
        s, h, truth = self.state, self.driver.health, self.driver.truth
        sample, taken = self.driver.latest, self.tracker.last
        sip = sample.sip if sample is not None else None
        return RobotSnapshot(
            name=self.name, x=s.x, y=s.y, theta=s.theta, v=s.v, omega=s.omega,
            v_cmd=self.v_cmd, omega_cmd=self.omega_cmd, battery_v=sip.battery_volts if sip else math.nan,
            motors_enabled=bool(sip and sip.motors_enabled),
            sip_rate_hz=h.sip_rate_hz, sips_received=h.sips, checksum_errors=h.checksum_errors,
            dropped_bytes=h.dropped_bytes, e_norm=math.nan,
            sip_age_s=h.last_sip_age if h.last_sip_age is not None else math.inf,
            dead_time=self.dead_time.estimate, link=h.state, pose_age_s=self.pose_age,
            sip_seq=taken.seq if taken is not None else -1, sip_at=taken.received_at if taken is not None else math.nan,
            filter_steps=self.tracker.take_steps(),
            **({} if truth is None else {"true_x": truth.x, "true_y": truth.y, "true_theta": truth.theta,
                                         "drift": truth.drift}),
        )


class Peer:
    """Another laptop's robot: what its agent said last (`heard`, set by the agent protocol each tick)."""

    ahead = None  # not ours to command

    def __init__(self, name: str, policy: str, timeout: float) -> None:
        self.name, self.policy, self.timeout = name, policy, timeout
        self.heard: Received | None = None

    @property
    def message(self) -> AgentMessage:
        assert self.heard is not None  # every peer has been heard before the first tick: the agents' start
        return self.heard.message

    @property
    def state(self) -> RobotState:
        return RobotState.from_wire(self.message.state)

    def view(self, now: float, carry: bool = True) -> RobotState:
        return self.state

    def plan(self, now: float) -> Plan:
        """Its agent planned it; its message left about when it came."""
        msg, at = self.message, self.heard.at if self.heard is not None else now
        if msg.planned is None:  # an older agent: its filtered state, as it was
            return Plan(at, self.state.pose, self.state.velocity)
        return Plan(at + msg.ahead, msg.planned, msg.command)

    @property
    def in_force(self) -> tuple[float, float]:
        """The command it is on, as its agent said."""
        return self.message.command

    @property
    def clamped(self) -> bool:
        """Whether the clamp cut its last command, as its agent said."""
        return self.message.clamped

    def commanded(self, sensed: RobotSnapshot, stopped: bool, e_norm: float) -> RobotSnapshot:
        """Its record of the tick: what its agent said (the tick commanded it not), with its |e_i| as we see it."""
        return sensed.with_command(sensed.v_cmd, sensed.omega_cmd, sensed.pose_age_s, e_norm)

    def stale(self, now: float) -> bool:
        """Silent for the timeout, or gone without a word: its agent's transport closed (its process killed, say)
        after a message that was no stop, which its peers hear at once instead of after the timeout."""
        return self.heard is not None and (now - self.heard.at > self.timeout or self.vanished)

    @property
    def vanished(self) -> bool:
        """Its agent left with no stop said (a stop's message, the team's completion too, is a goodbye)."""
        return self.heard is not None and self.heard.gone and not self.heard.message.stop

    @property
    def stale_why(self) -> str:
        if self.vanished:
            return "its agent is gone (its transport closed without a stop)"
        return f"no message from its agent in {self.timeout:g} s"

    def check(self, now: float) -> Check:
        msg, s = self.message, self.state
        stopped = msg.stop if msg.stop != COMPLETED else None  # a completed run ends ours as COMPLETED
        if not stopped and msg.policy != self.policy:  # consensus means one policy for all
            stopped = f"it runs another policy ({msg.policy or 'none'}; this agent: {self.policy or 'none'})"
        return Check(self.name, s.x, s.y, self.stale(now), None, s.v * math.cos(s.theta), s.v * math.sin(s.theta),
                     stopped=stopped, peer=True, stale_why=self.stale_why)

    def snapshot(self, now: float) -> RobotSnapshot:
        """What its agent said, and how fresh that is ("sips" are its messages); |e_i| is the tick's record's."""
        heard, msg, s = self.heard, self.message, self.state
        assert heard is not None
        truth = msg.truth if msg.truth is not None else (math.nan, math.nan, math.nan)
        link = LinkState.CLOSED if msg.stop else (LinkState.STALE if self.stale(now) else LinkState.OK)
        return RobotSnapshot(
            name=self.name, x=s.x, y=s.y, theta=s.theta, v=s.v, omega=s.omega,
            v_cmd=msg.command[0], omega_cmd=msg.command[1], battery_v=math.nan,
            motors_enabled=msg.enabled, sip_rate_hz=heard.rate_hz, sips_received=heard.count,
            checksum_errors=0, dropped_bytes=0, sip_age_s=now - heard.at, e_norm=math.nan,
            dead_time=msg.ahead, link=link, true_x=truth[0], true_y=truth[1], true_theta=truth[2],
        )


Member = LocalRobot | Peer
