"""The host side of one P3-DX while it runs: a SIP reader, THE velocity clamp, keep-alive, e-stop, health.

ARIA's connect sequence is `drivers.session`'s; `P3dx` opens the port, connects a session over it,
ENABLEs, and on a link fault closes the port and connects a session again.

Shaped like python-can's bus: one object owns the link, a reader thread (or the caller's `poll()`)
feeds every packet through one code path, `_is_shutdown` guards the loop, a context manager and an
atexit hook make sure the robot is told to stop and close. Every timeout, re-send timer and
staleness check reads the injected clock, so the same code runs in real time on hardware and in
lock-step on a `SimClock` against an in-process emulator (`threaded=False`).
"""

from __future__ import annotations

import atexit
import logging
import math
import threading
import weakref
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any

import serial

from drivers.clock import Clock, WallClock
from drivers.decoder import Pose, Sample, SipDecoder, Truth
from drivers.errors import InputError, LinkFault, P3dxError, WrongRobotError
from drivers.health import LinkHealth, LinkState
from drivers.link import open_link
from drivers.params import RobotParams
from drivers.session import AUTO_BAUD, DISLODGE_BAUDS, POLL_STEP_S, PacketLink, connect_session
from drivers.sip import BAUD_CODES, Command, ConfigPacket, Identity, ReaderStats, SimPose, encode_command, encode_sim_set_pose

log = logging.getLogger(__name__)

V_LIMIT = 0.4  # m/s: the project's absolute translational limit
W_LIMIT = 0.4  # rad/s: the project's absolute rotational limit

# keep-alive: ARIA re-sends every 500 ms; re-sending once 400 ms have passed keeps every gap
# within 500 ms as long as the link is serviced at least every 100 ms (reader thread: every 50 ms)
REFRESH_S = 0.4
# the motors: a lost ENABLE must not leave a robot disabled while the run commands it (issue 19)
MOTORS_RESEND_S = 0.2  # SIPs report the motors off: ENABLE again this often
MOTORS_GIVE_UP_S = 1.0  # SIPs still report them off this long after the first that did: a fault
# the stop on a link still open is repeated until the robot shows it took it, then the port is closed
STOP_RESEND_S = 0.1  # a SIP this long after the last stop still reports the motors on: the stop again
STOP_SILENT_S = 0.25  # no good SIP for 2.5 cycles after the stop: the robot took CLOSE (it ends its SIP stream)
STOP_CONFIRM_S = 0.7  # at most this long: the silence after a stop that had to be sent three times
RECONNECT_FIRST_S = 0.5  # back-off of `reconnect`: the first wait, doubled up to the last
RECONNECT_MAX_S = 4.0
POLL_WAIT_S = 0.05  # a back-off wait looks this often whether the robot was closed meanwhile


# the stop, in one write: what every way out of a run sends each robot (docs/design.md, safety invariant 2)
STOP_PACKETS = (encode_command(Command.VEL, 0), encode_command(Command.RVEL, 0), encode_command(Command.ENABLE, 0),
                encode_command(Command.CLOSE, 1))
STOP_SET = frozenset(STOP_PACKETS)


def clamp_velocity(v: float, omega: float, v_max: float = V_LIMIT, w_max: float = W_LIMIT) -> tuple[float, float]:
    """THE clamp: |v| <= v_max, |omega| <= w_max; NaN or infinity in either means stop (0, 0)."""
    if not (math.isfinite(v) and math.isfinite(omega)):
        return 0.0, 0.0
    return max(-v_max, min(v_max, float(v))), max(-w_max, min(w_max, float(omega)))


def wire_velocity(v: float, omega: float, w_max: float = W_LIMIT, carry: float = 0.0) -> tuple[int, int, float]:
    """Clamped (v, omega) as VEL mm/s and RVEL whole deg/s, and the rounding left over for the next command.

    RVEL has 1 deg/s resolution (0.0175 rad/s): a turn rate of 2.4 deg/s sent as 2 every cycle is a
    heading error that grows without end, and a formation loop then weaves around the step (a limit
    cycle of +/-11 deg on the 1 m run). So the part of a deg/s that rounding drops is `carry`ied into
    the next command (error feedback): 2, 3, 2, 2, 3 ... turns at 2.4 on average. The carry is never
    more than half a deg/s; zero is always sent as 0; the magnitude is capped at floor(degrees(w_max))
    (22 deg/s for 0.4 rad/s) so the wire never exceeds the clamp.
    """
    cap = math.floor(math.degrees(w_max) + 1e-9)
    if omega == 0.0:
        return int(round(v * 1000.0)), 0, 0.0
    wanted = math.degrees(omega) + carry
    deg = max(-cap, min(cap, round(wanted)))
    return int(round(v * 1000.0)), int(deg), max(-0.5, min(0.5, wanted - deg))


@dataclass(frozen=True)
class LinkSettings:
    """How the host reaches the robot and watches the link.

    `baud="auto"` tries every P3-DX rate on a serial link before the handshake. `hostbaud` (serial
    links only, as ARIA's SwitchToBaudRate 38400): 9600 baud carries a SIP with 16 sonar readings
    (89 bytes) in 93 of every 100 ms. `threaded` None: a reader thread unless the clock is simulated
    (a thread would spin on it). `reconnect_for`: after a link fault (adapter unplugged, socket
    closed) the reader thread calls `reconnect(reconnect_for)` itself; None leaves the fault standing.
    """

    baud: int | str = 9600
    hostbaud: bool = True
    low_latency: bool = False
    threaded: bool | None = None
    stale_after: float = 0.5  # s without a good SIP: the link is stale
    reconnect_for: float | None = None

    def __post_init__(self) -> None:
        if self.baud != AUTO_BAUD and self.baud not in BAUD_CODES:
            raise InputError(f"baud {self.baud} is not a P3-DX host rate; allowed: {sorted(BAUD_CODES)} or {AUTO_BAUD!r}")


@dataclass(frozen=True)
class SessionOptions:
    """What a session does with the robot: the clamp, the command watchdog, what it must be, where it is.

    `subclass`, if given, is what the robot must report (a p3dx-sh read as p3dx halves the odometry).
    `command_timeout`: with no `set_velocity` for that long the keep-alive sends zero instead of the
    last command, so a dead control thread cannot leave the robot driving. `sonar=False` sends SONAR 0
    after connecting: nothing here reads the sonar, and a SIP without it is 41 bytes. `simulator` (None:
    ask the robot, as ARIA does): a simulator gets SIM_SET_POSE to `start_pose` on connect (unless
    `place` is False: a probe must not move it), so its world is the run's, and SIM_STAT 2, so every
    SIP brings the true pose (`P3dx.truth`).
    """

    v_max: float = V_LIMIT
    w_max: float = W_LIMIT
    command_timeout: float | None = 1.0
    sonar: bool = False
    start_pose: Pose = (0.0, 0.0, 0.0)
    subclass: str | None = None
    simulator: bool | None = None
    place: bool = True
    name: str | None = None  # what messages call the robot (None: its URL)

    def __post_init__(self) -> None:
        for name, value, limit in (("v_max", self.v_max, V_LIMIT), ("w_max", self.w_max, W_LIMIT)):
            if not (0.0 < value <= limit):
                raise InputError(f"{name} = {value} is outside (0, {limit}]")


_LINK_FIELDS = {f.name for f in fields(LinkSettings)}
_SESSION_FIELDS = {f.name for f in fields(SessionOptions)}


Opener = Callable[..., serial.SerialBase]

_open_robots: weakref.WeakSet[P3dx] = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    """On interpreter exit, stop and close every robot still open."""
    for robot in list(_open_robots):
        robot.close()


class P3dx:
    """One P3-DX over one link: connect, read SIPs, command (v, omega), stop, close.

    Its `LinkSettings` and `SessionOptions` are given whole (`link=`, `session=`) or field by field
    as keywords (`P3dx(url, baud="auto", start_pose=(1, 0, 0))`), which override the whole ones.
    The link's state (`health.state`) is stored and changes only through `_become`: CONNECTING ->
    OK -> FAULT | RECONNECTING -> OK ..., and CLOSED, for good, from any of them.
    """

    def __init__(
        self,
        url: str,
        link: LinkSettings | None = None,
        session: SessionOptions | None = None,
        *,
        clock: Clock | None = None,
        opener: Opener = open_link,
        **overrides: Any,
    ) -> None:
        unknown = set(overrides) - _LINK_FIELDS - _SESSION_FIELDS
        if unknown:
            raise TypeError(f"P3dx() got unexpected keyword arguments: {', '.join(sorted(unknown))}")
        self.settings = replace(link or LinkSettings(), **{k: v for k, v in overrides.items() if k in _LINK_FIELDS})
        self.options = replace(session or SessionOptions(), **{k: v for k, v in overrides.items() if k in _SESSION_FIELDS})
        self.url = url
        self.auto_baud = self.settings.baud == AUTO_BAUD
        self.baud: int = DISLODGE_BAUDS[0] if self.auto_baud else int(self.settings.baud)
        self._first_baud = self.baud  # every session starts here: a HOSTBAUD holds for one session only
        threaded = self.settings.threaded
        self.threaded = not (clock is not None and clock.simulated) if threaded is None else threaded
        self.simulator = False  # known after connect
        self.reconnects = 0
        self._opener = opener
        self._clock: Clock = clock or WallClock()
        self._lock = threading.RLock()
        self._link: PacketLink | None = None
        self._thread: threading.Thread | None = None
        self._is_shutdown = False  # the reader thread's loop guard
        self._state = LinkState.CONNECTING
        self._released = False  # close() has let the port go
        self._stop_sent = False  # halt() wrote the stop on an ENABLEd session
        self._stop_sent_at = 0.0
        self.stop_report: str | None = None  # after close(): what the robot showed of the stop, one line
        self._enable_sent_at = 0.0
        self._enables = 0  # ENABLE 1 sent this session
        self._motors_off_since: float | None = None  # since when the SIPs report the motors off (None: on)
        self._estopped = False  # latched: every later command is zero
        self._paused = False  # a learning episode's stop, latched until `resume`: commands zero, motors off
        self._motors_held_off = False  # set_motors(False): the motors stay off, not ENABLEd again
        self.fault: BaseException | None = None  # why the link is (or was, before it closed) down
        self.identity: Identity | None = None
        self.params: RobotParams | None = None
        self._rx = SipDecoder(url)
        self._command: tuple[int, int] | None = None  # (VEL mm/s, RVEL deg/s) being reflected
        self._rvel_carry = 0.0  # deg/s the last RVEL's rounding left over (see wire_velocity)
        self._commanded_at = 0.0
        # set by whoever waits for this robot's SIPs (the run loop): set by the reader on every new SIP
        self.arrivals: threading.Event | None = None
        # called with each new SIP by the thread that read it (the reader thread), outside the driver's lock, for
        # a consumer that must not wait for a thread switch (the ROS node's pose). It must return quickly and
        # never block on I/O: the reader keeps the robot alive. An exception from it is a link fault.
        self.on_sample: Callable[[Sample], None] | None = None

    @property
    def name(self) -> str:
        """What messages call the robot: `SessionOptions.name`, or its URL."""
        return self.options.name or self.url

    @property
    def stale_after(self) -> float:
        return self.settings.stale_after

    @property
    def config(self) -> ConfigPacket | None:
        """The robot's CONFIG packet (None: it sent none within 1 s of OPEN)."""
        return self._rx.config

    def _become(self, state: LinkState) -> None:
        """The one place the link's state changes. CLOSED is latched: nothing leaves it."""
        with self._lock:
            if self._state is not LinkState.CLOSED:
                self._state = state

    # --- life cycle ----------------------------------------------------------------------------

    def connect(self) -> Identity:
        """ARIA's sequence: SYNC0/1/2 (a stale session is CLOSEd), OPEN, CONFIG, [HOSTBAUD], [SONAR 0],
        ENABLE 1.

        No SETO: like ARIA, odometry is anchored at the first SIP (which the tracker maps to
        `start_pose`), and a SETO racing SIPs already in flight would read as a jump.
        """
        if self._state is LinkState.CLOSED:
            raise LinkFault(f"{self.url}: robot was closed; make a new P3dx to reconnect")
        if self._state is not LinkState.CONNECTING:
            raise P3dxError(f"{self.url}: already connected")
        self.identity = self._open_session(self.options.start_pose)
        if self.threaded:
            self._start_reader()
        log.info("%s: connected to %s (%s)", self.url, self.identity.name, self.identity.subclass)
        return self.identity

    def reconnect(self, within: float = 30.0) -> Identity:
        """After a link fault (or a stale link): let the port go, reopen the same URL with back-off
        (0.5 s doubling to 4 s) for up to `within` seconds and run the whole connect sequence again.

        Reopen a `/dev/serial/by-id/...` path: it survives the adapter coming back under another
        ttyUSB number. The pose stays continuous (the new session starts from the last pose), the
        command is zero (motion never resumes by itself; an e-stop stays latched), and a different
        robot answering on the port is refused. Raises `LinkFault` when it gives up.
        """
        with self._lock:
            if self._state is LinkState.CLOSED:
                raise LinkFault(f"{self.url}: robot was closed; make a new P3dx to reconnect")
            if self.identity is None:
                raise P3dxError(f"{self.url}: never connected; call connect() first")
            self._become(LinkState.RECONNECTING)
            self._command = (0, 0)
            previous, latest = self.identity, self._rx.latest
        if threading.current_thread() is not self._thread:
            self._join_reader()
        self._close_port()
        self._link = None
        pose = self.options.start_pose if latest is None else latest.pose
        deadline, delay = self._clock.now() + within, RECONNECT_FIRST_S
        try:
            while True:
                try:
                    identity = self._open_session(pose, expect=previous)
                    break
                except WrongRobotError as exc:
                    raise LinkFault(str(exc)) from exc
                except (P3dxError, serial.SerialException, OSError) as exc:
                    if self._state is LinkState.CLOSED:
                        raise LinkFault(f"{self.url}: closed while reconnecting") from exc
                    if self._clock.now() + delay > deadline:
                        raise LinkFault(f"{self.url}: gave up reconnecting after {within:g} s; last: {exc}") from exc
                    log.info("%s: reconnect failed (%s); again in %.1f s", self.url, exc, delay)
                    self._wait_unless_closed(delay)
                    delay = min(2 * delay, RECONNECT_MAX_S)
        except LinkFault as exc:
            with self._lock:
                self.fault = exc  # what the health shows: why the link is down for good
                self._become(LinkState.FAULT)
            log.error("%s: %s", self.url, exc)
            raise
        with self._lock:
            self.identity, self.fault = identity, None
            self.reconnects += 1
        if threading.current_thread() is not self._thread:
            self._is_shutdown = False
            if self.threaded:
                self._start_reader()
        log.warning("%s: reconnected to %s (reconnect %d)", self.url, identity.name, self.reconnects)
        return identity

    def _open_session(self, start_pose: Pose, expect: Identity | None = None) -> Identity:
        """Open the port, run the session's connect sequence, ENABLE; on any failure tell the robot to
        CLOSE and let go. With `expect` (a reconnect), another robot is refused and a simulator stays put."""
        timeout = 0.0 if not self.threaded else 0.05
        self.baud = self._first_baud
        port = self._opener(self.url, baud=self.baud, timeout=timeout, low_latency=self.settings.low_latency)
        link = self._link = PacketLink(port, self._clock, self.url, self.baud, self._lock)
        _open_robots.add(self)
        try:
            o = self.options
            session = connect_session(
                link, auto_baud=self.auto_baud, hostbaud=self.settings.hostbaud, sonar=o.sonar,
                subclass=o.subclass, expect=expect, simulator=o.simulator,
                place_at=start_pose if expect is None and o.place else None,
            )
            self.baud, self.params, self.simulator = session.baud, session.params, session.simulator
            with self._lock:  # halt() takes the same lock: a robot closed meanwhile is never enabled
                if self._state is LinkState.CLOSED:
                    raise LinkFault(f"{self.url}: closed while connecting")
                # the wire has 1 mm and 1 degree: anchor the odometry where a simulator really put the robot
                self._rx.start(session.params, session.placed or start_pose, session.config)
                self._enables, self._motors_off_since, self._motors_held_off = 0, None, False  # a session ENABLEs
                self._enable()
                self._become(LinkState.OK)
        except (serial.SerialException, OSError) as exc:  # the peer hung up mid-sequence: one clear error
            self._abandon()
            raise LinkFault(f"{self.url}: link lost while connecting: {exc}") from exc
        except BaseException:
            self._abandon()
            raise
        return session.identity

    def _wait_unless_closed(self, seconds: float) -> None:
        until = self._clock.now() + seconds
        while self._state is not LinkState.CLOSED and self._clock.now() < until:
            self._clock.sleep(min(POLL_WAIT_S, until - self._clock.now()))

    def _start_reader(self) -> None:
        self._is_shutdown = False
        self._thread = threading.Thread(target=self._run, name=f"p3dx-reader {self.url}", daemon=True)
        self._thread.start()

    def halt(self) -> None:
        """Send VEL 0, RVEL 0, ENABLE 0, CLOSE now, without waiting. Latched, idempotent, never raises.

        A supervisor halts every robot first and closes them after, so no robot's stop waits for
        another's linger.
        """
        with self._lock:  # one critical section: no tick or keep-alive can write between the state and the stop
            if self._state is LinkState.CLOSED:
                return
            was_connected = self._state in (LinkState.OK, LinkState.FAULT)  # a session was ENABLEd on this link
            self._become(LinkState.CLOSED)
            self._is_shutdown = True
            self._command = (0, 0)
            self._stop_sent = self._link is not None and was_connected
            self._stop_sent_at = self._clock.now()
            if self._stop_sent:
                try:  # even after a reader fault: the write side may still reach the robot
                    self._write(*STOP_PACKETS)
                except Exception as exc:  # a stop must not raise
                    log.warning("%s: could not send the closing commands: %s", self.url, exc)

    def close(self) -> None:
        """`halt()`, then wait until the robot shows it took the stop (sending it again meanwhile, see
        `_confirm_stop`; `stop_report` says how it went), then close the port. Latched, idempotent,
        never raises."""
        with self._lock:
            if self._released:
                return
            self._released = True
        self.halt()
        self._join_reader()
        if self._stop_sent:  # also after a fault: the motors', or a reader's whose link still writes
            self.stop_report = f"{self.name}: {self._confirm_stop()}"
            log.info(self.stop_report)
        self._close_port()

    def __enter__(self) -> P3dx:
        if self._state is LinkState.CONNECTING:
            self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- commands ------------------------------------------------------------------------------

    def set_velocity(self, v: float, omega: float) -> tuple[float, float]:
        """Command (v m/s, omega rad/s) through THE clamp; returns what was actually sent (SI).

        After `e_stop()` only zero is sent. The command is re-sent by the keep-alive until replaced.
        """
        v_max, w_max = self.options.v_max, self.options.w_max
        v_c, w_c = clamp_velocity(v, omega, v_max, w_max)
        with self._lock:
            self._check_usable()
            if self._estopped or self._paused:
                v_c, w_c = 0.0, 0.0
            vel, rvel, self._rvel_carry = wire_velocity(v_c, w_c, w_max, self._rvel_carry)
            command = self._command = (vel, rvel)
            self._commanded_at = self._clock.now()
            self._send_command(command)
        return command[0] / 1000.0, math.radians(command[1])

    def stop(self) -> None:
        """VEL 0, RVEL 0 (what ARIA's `stop()` sends); not latched."""
        self.set_velocity(0.0, 0.0)

    def set_motors(self, on: bool) -> None:
        """ENABLE 1 or 0 on request (RosAria's enable_motors/disable_motors). Off: the command becomes
        zero and stays zero once they are on again (nothing resumes motion by itself), and the motors
        are held off (not ENABLEd again by the watch of the SIPs) until `set_motors(True)`. After an
        e-stop they stay off."""
        with self._lock:
            self._check_usable()
            self._motors_held_off = not on
            self._command, self._rvel_carry = (0, 0), 0.0
            if on and not self._estopped:
                self._send_command((0, 0))
                self._motors_off_since = None
                self._enable()
            else:
                self._write(encode_command(Command.VEL, 0), encode_command(Command.RVEL, 0),
                            encode_command(Command.ENABLE, 0))

    @property
    def motors_held_off(self) -> bool:
        """`set_motors(False)` holds them off."""
        return self._motors_held_off

    def set_sonar(self, on: bool) -> None:
        """SONAR 1 or 0: the firmware fires the sonar ring (and SIPs carry its readings) or not."""
        with self._lock:
            self._check_usable()
            self._write(encode_command(Command.SONAR, 1 if on else 0))

    def calibrate(self, command: Command, value: int) -> None:
        """One odometry calibration command (TICKSMM, DRIFTFACTOR, REVCOUNT), as RosAria's parameters of
        those names send it; anything else is refused (motion goes through `set_velocity` only)."""
        if command not in (Command.TICKSMM, Command.DRIFTFACTOR, Command.REVCOUNT):
            raise InputError(f"{command!r} is not a calibration command")
        with self._lock:
            self._check_usable()
            self._write(encode_command(command, int(value)))

    def relocate(self, pose: Pose) -> Pose:
        """Make `pose` (world frame) where the robot stands from its next SIP on, for a new episode of a session
        on the same link: a simulator is moved there first (SIM_SET_POSE, which leaves its odometry alone), a
        real robot must have been put there (by hand, or driven). Call it with the robot standing still: the
        odometry is anchored at whichever SIP comes next. Returns the pose as anchored (on a simulator, to
        the wire's 1 mm and 1 degree)."""
        with self._lock:
            self._check_usable()
            assert self.params is not None  # a usable robot is connected
            placed = pose
            if self.simulator:
                sim = SimPose.from_si(*pose)
                self._write(encode_sim_set_pose(sim))
                placed = sim.to_si()
            self._rx.start(self.params, placed)
            self._rx.latest = self._rx.truth = None  # no SIP yet in the new frame: a run waits for the next
            self._rx.placed = placed if self.simulator else None  # truth again once a SIMSTAT shows the move
        return placed

    def pause(self) -> bool:
        """VEL 0, RVEL 0, ENABLE 0 now, on the open link: the stop of a learning session's episode (a run's, for
        good, is `halt`). Latched until `resume`: every command sends zero and the motors stay off. Never raises;
        returns whether the packets were written."""
        with self._lock:
            self._paused = True
            self._command = (0, 0)
            if self._link is None or self._state is LinkState.CLOSED:
                return False
            try:
                self._write(encode_command(Command.VEL, 0), encode_command(Command.RVEL, 0),
                            encode_command(Command.ENABLE, 0))
            except Exception as exc:  # a stop reports, it does not raise
                self._set_fault(exc)
                return False
        return True

    @property
    def paused(self) -> bool:
        return self._paused

    def resume(self) -> None:
        """The motors enabled again after `pause`, for the session's next episode (the robot standing and placed):
        ENABLE 1, and commands go through again."""
        with self._lock:
            self._check_usable()
            if self._paused:
                self._paused = False
                self._motors_off_since = None
                self._enable()

    def e_stop(self) -> bool:
        """E_STOP, VEL 0, RVEL 0, ENABLE 0, latched: later commands only send zero.

        Never raises; returns whether the packets were written.
        """
        with self._lock:
            self._estopped = True
            self._command = (0, 0)
            if self._link is None or self._state is LinkState.CLOSED:
                return False
            try:
                self._write(
                    encode_command(Command.E_STOP),
                    encode_command(Command.VEL, 0),
                    encode_command(Command.RVEL, 0),
                    encode_command(Command.ENABLE, 0),
                )
            except Exception as exc:  # an emergency stop reports, it does not raise
                self._set_fault(exc)
                return False
        return True

    # --- reading -------------------------------------------------------------------------------

    def poll(self) -> Sample | None:
        """Read what is available, decode it, keep the robot alive; returns the latest sample.

        The reader thread runs exactly this; with `threaded=False` the caller calls it every tick.
        """
        with self._lock:
            self._check_usable()
        if self.threaded:
            return self._rx.latest
        try:
            self._service()
        except Exception as exc:
            self._set_fault(exc)
            raise LinkFault(f"{self.url}: link fault: {exc}") from exc
        return self._rx.latest

    def wait_sample(self, timeout: float = 1.0) -> Sample:
        """Wait (on the clock) for a first SIP after connect; LinkFault if none comes in `timeout`."""
        deadline = self._clock.now() + timeout
        while (latest := self.poll()) is None:
            if self._clock.now() >= deadline:
                raise LinkFault(f"{self.url}: connected, but no SIP arrived within {timeout:g} s")
            self._clock.sleep(POLL_STEP_S)
        return latest

    @property
    def latest(self) -> Sample | None:
        return self._rx.latest

    @property
    def truth(self) -> Truth | None:
        """The latest true pose from a simulator (None for a real robot, or before the first SIMSTAT)."""
        return self._rx.truth

    @property
    def stale(self) -> bool:
        """No good SIP within `stale_after` seconds of the injected clock."""
        latest = self._rx.latest
        return latest is None or self._clock.now() - latest.received_at > self.stale_after

    @property
    def health(self) -> LinkHealth:
        now = self._clock.now()
        with self._lock:
            latest, stats = self._rx.latest, self._link.reader.stats if self._link is not None else ReaderStats()
            state = LinkState.STALE if self._state is LinkState.OK and self.stale else self._state
            return LinkHealth(
                state=state,
                sip_rate_hz=self._sip_rate_at(now),
                sips=self._rx.sips,
                checksum_errors=stats.bad_checksum,
                dropped_bytes=stats.garbage_bytes,
                last_sip_age=None if latest is None else now - latest.received_at,
                fault=self.fault_text,
            )

    @property
    def fault_text(self) -> str | None:
        """Why the link is down, one line (None: it is not), as `health` says it, without the lock `health`
        shares with the reader thread: the run loop's checks read it on every robot's turn."""
        fault = self.fault
        return None if fault is None else f"{type(fault).__name__}: {fault}"

    # --- the one read path (thread and poll) ---------------------------------------------------

    def _run(self) -> None:
        while not self._is_shutdown:
            try:
                self._service()
            except Exception as exc:  # a dead reader becomes a visible fault
                if self._is_shutdown:
                    return
                self._set_fault(exc)
                if self.settings.reconnect_for is None:
                    return
                try:
                    self.reconnect(self.settings.reconnect_for)
                except P3dxError:
                    return  # gave up: the fault stands

    def _service(self) -> None:
        """Handle queued packets, read and handle what has arrived, then keep the robot alive."""
        link = self._link
        assert link is not None
        packets = list(link.inbox) + link.read_packets()
        link.inbox.clear()
        for packet in packets:
            with self._lock:  # what `health` reads together changes together
                sample = self._rx.feed(packet, self._clock.now())
                if sample is not None:
                    self._watch_motors(sample)
                    if self.arrivals is not None:
                        self.arrivals.set()
            hook = self.on_sample
            if sample is not None and hook is not None:
                hook(sample)  # outside the lock: a command from another thread does not wait for it
        self._reflect_state()

    def _enable(self) -> None:
        self._write(encode_command(Command.ENABLE, 1))
        self._enable_sent_at, self._enables = self._clock.now(), self._enables + 1

    def _watch_motors(self, sample: Sample) -> None:
        """ENABLE again while the SIPs report the motors off (as the keep-alive re-sends a command);
        still off `MOTORS_GIVE_UP_S` after the first SIP that said so: a fault, which stops the run.
        Not after an e-stop or the stop, which disable them on purpose."""
        if (sample.sip.motors_enabled or self._estopped or self._paused or self._motors_held_off
                or self._state is not LinkState.OK):
            self._motors_off_since = None
            return
        if self._motors_off_since is None:
            self._motors_off_since = sample.received_at
        off_for = sample.received_at - self._motors_off_since
        if off_for > MOTORS_GIVE_UP_S:
            raise LinkFault(f"motors of {self.name} not enabled: its SIPs report them off {off_for:.1f} s "
                            f"after {self._enables} ENABLE commands (motor switch off? a line losing commands?)")
        if sample.received_at - self._enable_sent_at >= MOTORS_RESEND_S:
            self._enable()

    def _reflect_state(self) -> None:
        """ARIA's state reflector: re-send the command (or PULSE) so no gap exceeds 500 ms."""
        now = self._clock.now()
        with self._lock:
            if self._state is not LinkState.OK or self._link is None or now - self._link.sent_at < REFRESH_S:
                return
            command = self._command
            timeout = self.options.command_timeout
            if command not in (None, (0, 0)) and timeout is not None and now - self._commanded_at > timeout:
                log.warning("%s: no velocity command for %.1f s; sending zero", self.url, timeout)
                command = self._command = (0, 0)
            if command is None:
                self._write(encode_command(Command.PULSE))
            else:
                self._send_command(command)

    def _sip_rate_at(self, now: float) -> float:
        """SIPs per second over the last second; 0 once the link is stale."""
        last = self._rx.rate.last
        return 0.0 if last is None or now - last > self.stale_after else self._rx.rate.rate

    # --- writing, faults, shutdown -------------------------------------------------------------

    def _send_command(self, command: tuple[int, int]) -> None:
        self._write(encode_command(Command.VEL, command[0]), encode_command(Command.RVEL, command[1]))

    def _write(self, *packets: bytes) -> None:
        """Write whole packets in one `write()` under the lock (ARIA drops a packet split by 100 ms).

        The one gate of the wire: once the stop has begun (CLOSED) only the stop's own packets pass,
        whoever asks (a tick that checked the state before the stop, the keep-alive thread)."""
        with self._lock:
            link = self._link
            if link is None:
                raise LinkFault(f"{self.url}: link is not open")
            if self._state is LinkState.CLOSED and not set(packets) <= STOP_SET:
                raise LinkFault(f"{self.url}: robot link is closed; only the stop goes out")
            link.write(*packets)

    def _check_usable(self) -> None:
        state = self._state
        if state is LinkState.RECONNECTING:
            raise LinkFault(f"{self.url}: reconnecting after a link fault: {self.fault}")
        if state is LinkState.FAULT:
            raise LinkFault(f"{self.url}: link fault: {self.fault}") from self.fault
        if state is LinkState.CLOSED:
            raise LinkFault(f"{self.url}: robot link is closed")
        if state is LinkState.CONNECTING:
            raise LinkFault(f"{self.url}: not connected; call connect() first")

    def _set_fault(self, exc: BaseException) -> None:
        with self._lock:
            if self.fault is None:
                self.fault = exc
                log.error("%s: link fault: %s", self.url, exc)
            if self._state is LinkState.OK:
                self._become(LinkState.FAULT)

    def _join_reader(self) -> None:
        self._is_shutdown = True
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)

    def _confirm_stop(self) -> str:
        """Read the robot after the stop until it shows it took it: a SIP reporting the motors off, or
        its SIPs ending (a robot ends its stream on CLOSE; silence counts only if SIPs were coming
        before the stop). A SIP that still reports them on a cycle after the last stop means the stop
        was lost: send it again. At most `STOP_CONFIRM_S`, which also gives an in-process emulator,
        stepped by our clock, the time to read CLOSE. A link that fails meanwhile ends the wait."""
        clock, link, latest = self._clock, self._link, self._rx.latest
        start, last_sent, stops = clock.now(), self._stop_sent_at, 1
        heard = latest.received_at if latest is not None else -math.inf  # the last good SIP
        flowing = last_sent - heard < STOP_SILENT_S
        try:
            while link is not None and (now := clock.now()) < start + STOP_CONFIRM_S:
                quiet_since = max(heard, last_sent)
                if now - quiet_since >= STOP_SILENT_S:
                    if not flowing:
                        return f"stop sent, not confirmed: no SIP came for {now - heard:.1f} s, before it or after"
                    return f"stop confirmed: no SIP for {STOP_SILENT_S:g} s after {stops} stop(s) (the robot took CLOSE)"
                packet = link.next_packet(min(start + STOP_CONFIRM_S, quiet_since + STOP_SILENT_S) - now)
                with self._lock:
                    sample = None if packet is None else self._rx.feed(packet, clock.now())
                if sample is None:
                    continue
                heard = sample.received_at
                if not sample.sip.motors_enabled:
                    return f"stop confirmed: SIPs report the motors disabled after {stops} stop(s)"
                if heard - last_sent >= STOP_RESEND_S:
                    self._write(*STOP_PACKETS)
                    last_sent, stops = clock.now(), stops + 1
        except Exception as exc:  # the robot hanging up after CLOSE is expected
            return f"stop sent {stops} time(s); the link ended: {exc}"
        return f"stop NOT confirmed within {STOP_CONFIRM_S:g} s: its SIPs still report the motors on after {stops} stops"

    def _abandon(self) -> None:
        """A failed connect: tell a robot that may be half open to CLOSE, then let the port go."""
        try:
            self._write(encode_command(Command.CLOSE, 1))
        except Exception:
            pass
        self._close_port()
        self._link = None

    def _close_port(self) -> None:
        link = self._link
        if link is not None:
            try:
                link.close()
            except Exception as exc:
                log.debug("%s: closing the port: %s", self.url, exc)
        _open_robots.discard(self)

