"""The P3-DX controller firmware (ARCOS/AROS) as a state machine over the shared codec.

Bytes in (`receive`, from a transport thread), time in (`tick`, from the clock), packets out (the
`send` callback a transport attaches, one whole packet per call). Everything runs on the injected
clock: with a `SimClock` the firmware is a clock listener and needs no thread. Transports reach it
through a `mock_robot.link.FaultyLink`, which applies the link's faults; the robot's own are here.

Choices where the sources disagree or are silent:
* Handshake: IDs 0/1/2 are SYNCs until SYNC2 is answered; an out-of-sequence SYNC is answered and its
  number adopted (MobileSim). ID 2 *with* an argument (ARIA's CLOSE int 1) is CLOSE in every state.
* The session starts when SYNC2 is answered (MobileSim): from then on commands are obeyed, SIPs flow
  only after OPEN. Commands before SYNC2 are ignored and counted (`out_of_state`).
* Motors are disabled at session start; motion commands while disabled or during an E_STOP are
  ignored (counted); ENABLE 0 clears the setpoint, so nothing moves on a stale command later.
* E_STOP decelerates with the absolute maxima and clears once both wheels are at rest.
* Watchdog: no valid packet for `watchdog_ms` halts the wheels (normal deceleration). A PULSE feeds it
  but does not release the halt; the next other command does, and the last motion command resumes.
  So a dead client's reconnect (SYNC0 = PULSE) meets a stopped robot sending 0x32 SIPs, which ARIA
  recognises as a stale session and CLOSEs; an ARIA that is alive re-sends VEL every 500 ms.
* Response (`settings.response`): a motion setpoint may take effect only `dead_time_ms` after receipt,
  at a SIP slot if `on_cycle` (a simulator's update loop); STOP, E_STOP and ENABLE act at once and
  drop setpoints still pending, so nothing sent before a stop starts the robot again.
* CLOSE, or the transport losing its client, ends the session: back to NOSYNC, wheels ramp down,
  SET* limits revert to the FLASH values; odometry survives (only SETO or a power cycle resets it).
"""

from __future__ import annotations

import math
import threading
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import ClassVar

import numpy as np

from drivers.clock import Clock, WallClock
from drivers.geometry import wrap_angle
from drivers.sip import (
    BAUD_CODES,
    WHEEL_STALL_BITS,
    CodecError,
    Command,
    CommandPacket,
    EncoderCounts,
    PacketReader,
    SimPose,
    SimStat,
    StandardSip,
    decode_command,
    decode_sim_set_pose,
    encode_config,
    encode_encoder,
    encode_identity,
    encode_simstat,
    encode_sip,
    frame,
    split_vel2,
)
from mock_robot.faults import Faults
from mock_robot.kinematics import Drive, MotionLimits, Pose, Setpoint
from mock_robot.response import Response
from mock_robot.settings import RobotSettings, SipTypePolicy
from mock_robot.timer import attach, detach

Send = Callable[[bytes], None]
WALL_CLOCK = WallClock()  # shared, so robots made without a clock share one ticker thread


class State(Enum):
    NOSYNC = "nosync"
    SYNC0 = "sync0-echoed"
    SYNC1 = "sync1-echoed"
    READY = "ready"  # SYNC2 answered: session started, no SIPs yet
    OPEN = "open"  # SIPs streaming
    OFF = "power-off"


HANDSHAKE = (State.NOSYNC, State.SYNC0, State.SYNC1)
SESSION = (State.READY, State.OPEN)
MOTION = frozenset({Command.VEL, Command.MOVE, Command.RVEL, Command.ROTATE, Command.VEL2, Command.HEAD,
                    Command.DHEAD, Command.DCHEAD})
# known commands the firmware accepts and does nothing with (MobileSim ignores them too)
NO_OPS = frozenset({Command.POLLING, Command.SAY, Command.JOYINFO, Command.DIGOUT, Command.IOREQUEST,
                    Command.BUMPSTALL, Command.BATTERYINFO, Command.SIM_MESSAGE})
BAUDS = {code: baud for baud, code in BAUD_CODES.items()}


@dataclass
class Counters:
    """What the firmware saw and did, for tests."""

    commands: Counter[int] = field(default_factory=Counter)  # valid packets by command number
    unknown: int = 0  # commands the firmware does not implement
    out_of_state: int = 0  # commands before the session started
    out_of_sequence_syncs: int = 0
    ignored_motion: int = 0  # motion commands while motors disabled or E_STOP in progress
    sips_sent: int = 0
    sips_stalled: int = 0  # SIPs withheld by a stall fault
    encoder_packets: int = 0
    watchdog_trips: int = 0
    sessions: int = 0  # SYNC2 answered
    boots: int = 1


class Firmware:
    """One robot's controller. Thread-safe: `receive`, `tick` and the accessors share one lock."""

    def __init__(self, settings: RobotSettings = RobotSettings(), clock: Clock | None = None,
                 faults: Faults = Faults(), *, log_limit: int = 100_000) -> None:
        self.settings = settings
        self.clock: Clock = clock or WALL_CLOCK
        self.params = settings.params
        self.cycle_s = settings.sip_cycle_ms / 1000.0
        seeds = np.random.SeedSequence(settings.seed).spawn(2)
        self.faults = faults  # the robot's own are applied here; the link's by the transport's FaultyLink
        self.link_seed = seeds[1]  # the link's byte faults draw from it (mock_robot.link)
        self.drive = Drive(self.params, np.random.default_rng(seeds[0]), substep_s=settings.substep_s,
                           encoder_noise=settings.encoder_noise, slip=settings.slip,
                           stage_ramp=settings.response.stage_ramp)
        self.response = settings.response
        self._pending: deque[tuple[float, CommandPacket]] = deque()  # (due time, motion command)
        self.counters = Counters()
        self.log: deque[tuple[float, CommandPacket]] = deque(maxlen=log_limit)
        self.sip_lateness: deque[float] = deque(maxlen=log_limit)  # seconds each SIP left after its slot
        self.sip_sent: deque[float] = deque(maxlen=log_limit)  # the clock time each SIP left
        self._lock = threading.RLock()
        self._send: Send | None = None
        self._hang_up: Callable[[], None] | None = None
        self.on_deadline: Callable[[Firmware, float], None] | None = None  # set by a wall ticker
        self._started = False
        self.t0 = self._t = self.clock.now()
        self._battest_dv: int = 0  # BATTEST's voltage override, decivolts (0: none)
        self.host_baud: int | None = None  # last HOSTBAUD, in baud, kept for inspection
        self.line_baud = settings.serial_baud  # the rate the serial port talks now (only a pty models it)
        self.reader = PacketReader()
        self._reset_controller()
        if faults.stale_session:  # a dead client's session: OPEN and streaming, nobody listening
            self._start_session()
            self._open(CommandPacket(Command.OPEN, 1))

    # --- lifecycle --------------------------------------------------------------------------

    def _reset_controller(self) -> None:
        """Power-on state: NOSYNC, FLASH limits, no setpoint (odometry is the caller's business)."""
        self.state = State.NOSYNC
        self._end_session_state()
        self.reader.reset()

    def _end_session_state(self) -> None:
        self.line_baud = self.settings.serial_baud  # a HOSTBAUD holds for one session only
        self.limits: MotionLimits = self.settings.limits
        self._drive_key: tuple[MotionLimits, Response] | None = None  # what `_drive_lim` was formed from
        self._drive_lim = self.limits
        self.setpoint = Setpoint()
        self._pending.clear()
        self.motors_enabled = False
        self.estop = False
        self.sonar_on = False
        self.encoder_stream = 0  # 0 off, 1 one packet, 2+ continuous
        self.simstat_stream = False  # SIM_STAT 2: a SIMSTAT before every SIP (AMRISim's order)
        self._halted = False  # by the watchdog
        self._last_rx = self._t
        self._next_sip = math.inf
        self._sip_base, self._sip_index = self._t, 0

    def attach(self, send: Send, hang_up: Callable[[], None] | None = None) -> None:
        """A transport connects: `send` gets each packet, `hang_up` (if any) closes the link on CLOSE."""
        with self._lock:
            self._send, self._hang_up = send, hang_up

    def detach(self) -> None:
        with self._lock:
            self._send = self._hang_up = None

    @property
    def attached(self) -> bool:
        return self._send is not None

    def link_closed(self) -> None:
        """The transport lost its client (socket closed, port closed): the session ends (MobileSim)."""
        with self._lock:
            self._advance(self.clock.now())
            if self.state in SESSION:
                self._end_session()

    def start(self) -> None:
        """Run on the clock: a `SimClock` listener, or the process's wall-clock ticker thread."""
        with self._lock:
            if not self._started:
                self._started = True
                attach(self)

    def stop(self) -> None:
        with self._lock:
            if self._started:
                self._started = False
                detach(self)

    # --- what tests read --------------------------------------------------------------------

    @property
    def true_pose(self) -> tuple[float, float, float]:
        """Where the robot really is: (x m, y m, theta rad) in the simulator's world: (0, 0, 0) at boot, as
        AMRISim's first robot with --nomap, until a SIM_SET_POSE moves it."""
        with self._lock:
            self._advance(self.clock.now())
            p = self.drive.true_pose
            return p.x, p.y, p.theta

    @property
    def odometry(self) -> tuple[float, float, float]:
        """What the firmware believes: (x mm, y mm, theta rad) since boot or the last SETO."""
        with self._lock:
            self._advance(self.clock.now())
            p = self.drive.odometry
            return p.x, p.y, p.theta

    @property
    def velocity(self) -> tuple[float, float]:
        """Actual (v mm/s, omega rad/s)."""
        with self._lock:
            self._advance(self.clock.now())
            return self.drive.v, self.drive.w

    @property
    def battery_v(self) -> float:
        dropped = self.faults.battery_v(self._t - self.t0)
        if dropped is not None:
            return dropped
        if self._battest_dv:
            return self._battest_dv / 10.0
        hours = (self._t - self.t0) / 3600.0
        return max(0.0, self.settings.battery_v - self.settings.battery_drain_v_per_h * hours)

    def commands(self, number: int | None = None, since: float = -math.inf) -> list[tuple[float, CommandPacket]]:
        """The command log (receive time, packet), optionally one command number, from `since` on."""
        with self._lock:
            return [(t, c) for t, c in self.log if t >= since and (number is None or c.command == number)]

    # --- input ------------------------------------------------------------------------------

    def receive(self, data: bytes) -> None:
        """Bytes from the host, in chunks of any size; garbage and bad packets are skipped and counted."""
        with self._lock:
            now = self.clock.now()
            before = self.next_deadline()
            self._advance(now)
            self._power_events(now)
            if self.state is not State.OFF:
                self._feed(data, now)
            after = self.next_deadline()
            if after < before and self.on_deadline is not None:
                self.on_deadline(self, after)

    def _feed(self, data: bytes, now: float) -> None:
        for packet in self.reader.feed(data):
            cmd = decode_command(packet)
            self.counters.commands[cmd.command] += 1
            self.log.append((now, cmd))
            self._handle(cmd, now)

    def _handle(self, cmd: CommandPacket, now: float) -> None:
        n = cmd.command
        if n == Command.CLOSE and (cmd.arg is not None or self.state in SESSION):
            self._close()
            return
        if self.state in HANDSHAKE:
            if n in (0, 1, 2):
                self._sync(n)
            else:
                self.counters.out_of_state += 1
            return
        self._last_rx = now
        if self._halted and n != Command.PULSE:
            self._halted = False  # the watchdog releases: the last command resumes
        if n in MOTION:
            if not self.motors_enabled or self.estop:
                self.counters.ignored_motion += 1
            elif self.response.lags:
                self._pending.append((self._due(now), cmd))
            else:
                self._motion(cmd)
            return
        handler = self._HANDLERS.get(n)
        if handler is not None:
            handler(self, cmd)
        elif n not in NO_OPS:
            self.counters.unknown += 1

    def _sync(self, n: int) -> None:
        expected = {State.NOSYNC: 0, State.SYNC0: 1, State.SYNC1: 2}[self.state]
        if n != expected:
            self.counters.out_of_sequence_syncs += 1  # MobileSim: answer it and adopt its number
        if n == 2:
            self._emit(encode_identity(self.settings.identity))
            self._start_session()
        else:
            self._emit(frame(n))
            self.state = (State.SYNC0, State.SYNC1)[n]

    def _start_session(self) -> None:
        self._end_session_state()
        self.state = State.READY
        self.sonar_on = True  # MobileSim: "ARIA assumes sonar are on at start"
        self.counters.sessions += 1

    def _close(self) -> None:
        hang_up = self._hang_up
        self._end_session()
        if hang_up is not None:
            hang_up()

    def _end_session(self) -> None:
        self._end_session_state()
        self.state = State.NOSYNC

    # --- commands ---------------------------------------------------------------------------

    def _motion(self, cmd: CommandPacket) -> None:
        sp, arg = self.setpoint, cmd.int_arg()
        if cmd.command == Command.VEL2:
            left, right = split_vel2(arg, self.params.vel2_divisor)
            self.setpoint = Setpoint((left + right) / 2.0, self.params.omega_from_wheels(left, right), wheels=True)
            return
        if sp.wheels:  # leaving independent-wheel mode: the other component stops
            sp = self.setpoint = Setpoint()
        if cmd.command == Command.VEL:
            sp.v, sp.distance = float(arg), None
        elif cmd.command == Command.MOVE:  # this far from here, at up to SETV, stopping on the spot
            sp.v, sp.distance = 0.0, float(arg)
        elif cmd.command in (Command.RVEL, Command.ROTATE):
            sp.w, sp.heading = math.radians(arg), None
        elif cmd.command == Command.HEAD:
            sp.heading = wrap_angle(math.radians(arg))
        elif cmd.command == Command.DHEAD:  # relative to the current heading
            sp.heading = wrap_angle(self.drive.odometry.theta + math.radians(arg))
        else:  # DCHEAD: relative to the heading setpoint (the current heading if there is none)
            base = sp.heading if sp.heading is not None else self.drive.odometry.theta
            sp.heading = wrap_angle(base + math.radians(arg))

    def _due(self, now: float) -> float:
        """When a motion command received at `now` takes effect (at the next SIP slot if on_cycle)."""
        due = now + self.response.dead_time_ms / 1000.0
        if self.response.on_cycle:
            due = self._sip_base + math.ceil((due - self._sip_base) / self.cycle_s - 1e-9) * self.cycle_s
        return due

    def _open(self, cmd: CommandPacket) -> None:
        if self.state is State.READY:
            self.state = State.OPEN
            self._sip_base, self._sip_index = self._t, 1
            self._next_sip = self._t + self.cycle_s

    def _enable(self, cmd: CommandPacket) -> None:
        self.motors_enabled = cmd.int_arg() != 0
        if not self.motors_enabled:
            self._stop(cmd)

    def _set_limit(self, cmd: CommandPacket) -> None:
        arg, tops, lim = cmd.int_arg(), self.settings.tops, self.limits
        n = cmd.command
        if n == Command.SETV:
            self.limits = lim.with_(trans_vel_max=min(abs(arg), tops.trans_vel_max))
        elif n == Command.SETRV:
            self.limits = lim.with_(rot_vel_max=min(abs(arg), tops.rot_vel_max))
        elif arg and n == Command.SETA:
            key = "trans_accel" if arg > 0 else "trans_decel"
            self.limits = lim.with_(**{key: min(abs(arg), tops.trans_accel)})
        elif arg and n == Command.SETRA:
            key = "rot_accel" if arg > 0 else "rot_decel"
            self.limits = lim.with_(**{key: min(abs(arg), tops.rot_accel)})

    def _stop(self, cmd: CommandPacket) -> None:
        self.setpoint = Setpoint()
        self._pending.clear()

    def _estop(self, cmd: CommandPacket) -> None:
        self._stop(cmd)
        self.estop = self.drive.moving

    def _seto(self, cmd: CommandPacket) -> None:
        self.drive.reset_odometry()

    def _config(self, cmd: CommandPacket) -> None:
        if self.settings.answers_config:
            self._emit(encode_config(self.settings.config(self.limits)))

    def _encoder(self, cmd: CommandPacket) -> None:
        self.encoder_stream = max(0, cmd.int_arg())

    def _sonar(self, cmd: CommandPacket) -> None:
        self.sonar_on = cmd.int_arg() != 0

    def _hostbaud(self, cmd: CommandPacket) -> None:
        """Switch the serial port's rate at once: the host must follow, as ARIA does, or hear noise."""
        baud = BAUDS.get(cmd.int_arg())
        if baud is not None:
            self.host_baud = baud
            if self.settings.honours_hostbaud:
                self.line_baud = baud

    def _battest(self, cmd: CommandPacket) -> None:
        self._battest_dv = max(0, cmd.int_arg())

    def _pulse(self, cmd: CommandPacket) -> None:
        pass  # feeding the watchdog is all it does

    # the simulator's extensions (SIM_SET_POSE 224, SIM_RESET 225, SIM_STAT 237), answered as AMRISim does:
    # the true pose is the simulator's world

    def _sim_set_pose(self, cmd: CommandPacket) -> None:
        try:
            x, y, th = decode_sim_set_pose(cmd.data).to_si()
        except CodecError:
            self.counters.unknown += 1  # too short to be one: ignored, as an unknown command
            return
        self.drive.true_pose = Pose(x, y, th)

    def _sim_reset(self, cmd: CommandPacket) -> None:
        self.drive.true_pose = Pose()
        self.drive.reset_odometry()

    def _sim_stat(self, cmd: CommandPacket) -> None:
        arg = cmd.int_arg()
        if arg == 1:
            self._emit(encode_simstat(self.simstat()))
        elif arg in (0, 2):
            self.simstat_stream = arg == 2

    def simstat(self) -> SimStat:
        """The SIMSTAT packet now: the true pose in mm and whole degrees."""
        p = self.drive.true_pose
        pose = SimPose.from_si(p.x, p.y, p.theta)
        modelled = 0x04 if self.settings.encoder_noise or self.settings.slip else 0
        cycle = int(self.cycle_s * 1000)
        return SimStat(flags=modelled, sim_interval_ms=cycle, real_interval_ms=cycle, last_interval_ms=cycle,
                       x_mm=pose.x_mm, y_mm=pose.y_mm, th_deg=pose.th_deg)

    _HANDLERS: ClassVar[dict[int, Callable[[Firmware, CommandPacket], None]]] = {
        Command.PULSE: _pulse,
        Command.OPEN: _open,
        Command.ENABLE: _enable,
        Command.SETV: _set_limit,
        Command.SETA: _set_limit,
        Command.SETRV: _set_limit,
        Command.SETRA: _set_limit,
        Command.SETO: _seto,
        Command.STOP: _stop,
        Command.E_STOP: _estop,
        57: _estop,  # MobileSim honours 57 as an E_STOP too
        Command.CONFIG: _config,
        Command.ENCODER: _encoder,
        Command.SONAR: _sonar,
        Command.HOSTBAUD: _hostbaud,
        Command.BATTEST: _battest,
        Command.SIM_SET_POSE: _sim_set_pose,
        Command.SIM_RESET: _sim_reset,
        Command.SIM_STAT: _sim_stat,
    }

    # --- time -------------------------------------------------------------------------------

    def next_deadline(self) -> float:
        """The next clock time at which `tick` has something to do (a SIP, a setpoint due, the power)."""
        with self._lock:
            due = self._pending[0][0] if self._pending else math.inf
            return min(self._next_sip, due, self.t0 + self.faults.next_power_event(self._t - self.t0))

    def tick(self, now: float, wait: bool = True) -> float | None:
        """Advance to `now`: kinematics, watchdog, power, every SIP whose slot has come; returns the
        next deadline. `wait=False` (the wall ticker all robots share) returns None at once if the
        robot is busy with its input, so a client flooding one robot cannot hold up the others."""
        if not self._lock.acquire(blocking=wait):
            return None
        try:
            self._tick(now)
            return self.next_deadline()
        finally:
            self._lock.release()

    def _tick(self, now: float) -> None:
        self._power_events(now)
        while self._next_sip <= now:
            slot = self._next_sip
            self._advance(slot)
            self._power_events(slot)
            if self.state is not State.OPEN:
                break
            self._sip(now, slot)
            self._sip_index += 1  # slots from a count, not a running sum: no drift
            self._next_sip = self._sip_base + self._sip_index * self.cycle_s
        self._advance(now)

    def _advance(self, t: float) -> None:
        """Integrate the drive to t, applying pending setpoints at their due times on the way."""
        while self._pending and self._pending[0][0] <= t:
            due, cmd = self._pending.popleft()
            self._advance_to(due)
            self._motion(cmd)
        self._advance_to(t)

    def _advance_to(self, t: float) -> None:
        """Integrate the drive to t, tripping the watchdog at its exact time on the way."""
        if t <= self._t:
            return
        wd = self.settings.watchdog_ms / 1000.0
        if wd > 0 and self.state in SESSION and not self._halted and self._last_rx + wd <= t:
            trip = max(self._last_rx + wd, self._t)
            self._integrate(trip - self._t)
            self._t = trip
            self._halted = True
            self.counters.watchdog_trips += 1
        self._integrate(t - self._t)
        self._t = t

    def _integrate(self, dt: float) -> None:
        if dt <= 0:
            return
        if self.faults.wheel_stalled(self._t - self.t0):  # a blocked wheel: the drive comes to a halt
            self.drive.advance(dt, Setpoint(), self.settings.tops)
            return
        if self.estop:
            self.drive.advance(dt, Setpoint(), self.settings.tops)
            self.estop = self.drive.moving
        else:
            self.drive.advance(dt, Setpoint() if self._halted else self.setpoint, self._drive_limits())

    def _drive_limits(self) -> MotionLimits:
        """The limits the drive integrates with (the response's overrides on the current ones), formed again
        only when the limits or the response are others (a SET*, a lag sweep): not at each of a tick's steps."""
        key = (self.limits, self.response)
        if self._drive_key is None or self._drive_key[0] is not key[0] or self._drive_key[1] is not key[1]:
            self._drive_key, self._drive_lim = key, self.response.drive_limits(self.limits)
        return self._drive_lim

    def _power_events(self, now: float) -> None:
        if self.faults.power_off(now - self.t0):
            if self.state is not State.OFF:
                self._advance(now)
                self.drive.halt()
                self._reset_controller()
                self.state = State.OFF
        elif self.state is State.OFF:  # power back: a fresh boot
            self._reset_controller()
            self.drive.reset_odometry()
            self.counters.boots += 1

    # --- output -----------------------------------------------------------------------------

    def _sip(self, now: float, slot: float) -> None:
        if self.faults.sip_stalled(slot - self.t0) or self.faults.sips_stopped(self.counters.sips_sent):
            self.counters.sips_stalled += 1
            return
        self.counters.sips_sent += 1
        self.sip_lateness.append(now - slot)
        self.sip_sent.append(now)
        if self.simstat_stream:
            self._emit(encode_simstat(self.simstat()))
        self._emit(self.faults.sip_bytes(encode_sip(self.standard_sip()), self.counters.sips_sent))
        if self.encoder_stream:
            left, right = (int(round(m * self.settings.ticks_mm)) for m in self.drive.wheel_travel)
            self._emit(encode_encoder(EncoderCounts(_int32(left), _int32(right))))
            self.counters.encoder_packets += 1
            if self.encoder_stream == 1:
                self.encoder_stream = 0

    def standard_sip(self) -> StandardSip:
        """The SIP for the current state, in firmware units (the standard SIP layout; positions wrap at 15 bits)."""
        p, odo, d = self.params, self.drive.odometry, self.drive
        thpos = _thpos(odo.theta, p.angle_conv_rad)
        heading = self.setpoint.heading
        left, right = p.wheels_from_unicycle(d.v, d.w)
        battery = int(round(self.battery_v * 10))
        sonar_range = self.settings.sonar_range_mm
        sonars: tuple[tuple[int, int], ...] = ()
        if self.sonar_on and sonar_range is not None:
            sonars = tuple((i, int(sonar_range / p.range_conv_mm)) for i in range(self.settings.sonar_discs))
        moving = self.settings.sip_type is SipTypePolicy.BY_MOTION and d.moving
        rel = self._t - self.t0
        return StandardSip(
            moving=moving,
            xpos=int(round((odo.x + 1000.0 * self.faults.pose_offset_m(rel)) / p.dist_conv_mm)) % 32768,
            ypos=int(round(odo.y / p.dist_conv_mm)) % 32768,
            thpos=thpos,
            lvel=int(round(left / p.vel_conv_mm_s)),
            rvel=int(round(right / p.vel_conv_mm_s)),
            battery=min(battery, 255),
            stall_bumpers=WHEEL_STALL_BITS if self.faults.wheel_stalled(rel) else 0,
            control=thpos if heading is None else _thpos(heading, p.angle_conv_rad),
            flags=(0x0001 if self.motors_enabled else 0) | (0x001E if self.sonar_on else 0),
            sonars=sonars,
            grip_state=0,
            anport=0,
            analog=0,
            digin=0xFF,
            digout=0xFF,
            battery_x10=battery,
            charge_state=0,
            rotvel_x10=int(round(math.degrees(d.w) * 10)),
            fault_flags=0,
            latvel=0,
            temperature=-127,
            soc=0,
        )

    def _emit(self, packet: bytes) -> None:
        if self.state is not State.OFF and self._send is not None:
            self._send(packet)


def _thpos(theta: float, angle_conv: float) -> int:
    """THPOS in [-2048, 2047] (MobileSim's range)."""
    return (int(round(theta / angle_conv)) + 2048) % 4096 - 2048


def _int32(value: int) -> int:
    return (value + 2**31) % 2**32 - 2**31
