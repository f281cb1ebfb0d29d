"""The host side of one P3-DX: ARIA's connect sequence, a SIP reader, THE velocity clamp, keep-alive.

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
from collections import deque
from dataclasses import dataclass
from typing import Callable

import serial

from drivers.clock import Clock, WallClock
from drivers.errors import HandshakeError, InputError, LinkFault, P3dxError, WrongRobotError
from drivers.link import ONE_CLIENT_HINT, is_serial_device, open_link
from drivers.odometry import Odometry, OdometryTracker
from drivers.params import RobotParams, params_for
from drivers.sip import (
    BAUD_CODES,
    SIMSTAT_EVERY_SIP,
    SIP_TYPES,
    CodecError,
    Command,
    Identity,
    Packet,
    PacketReader,
    PacketType,
    RobotConfig,
    SimPose,
    StandardSip,
    decode_config,
    decode_identity,
    decode_simstat,
    decode_sip,
    encode_command,
    encode_sim_set_pose,
)

log = logging.getLogger(__name__)

V_LIMIT = 0.4  # m/s: the project's absolute translational limit
W_LIMIT = 0.4  # rad/s: the project's absolute rotational limit

# ARIA's connect timing (`ArRobot::asyncConnectHandler`, defaults of the `ArRobot` constructor)
CYCLE_S = 0.1
SYNC_REPLY_S = 1.0  # wait for each SYNC reply
SYNC_SILENT_TRIES = 6  # ARIA: "no robot responding" when noPacketCount > 5
SYNC_MAX_ATTEMPTS = 50  # ARIA: "Failed to connect to robot" after 50 attempts
STALE_CLOSE_S = 0.2  # after a stale SIP, CLOSE every SIP seen for 2 cycles
CONFIG_WAIT_S = 1.0  # the CONFIG packet is optional: wait at most 1 s after OPEN
CONFIG_RESEND_S = 0.2
SWITCH_BAUD = 38400  # P3-DX `SwitchToBaudRate`
BAUD_VERIFY_S = 0.9
BAUD_SETTLE_S = 0.05  # after HOSTBAUD has left, before our UART changes rate: the robot switches first
DISLODGE_BAUDS = (9600, 38400, 115200, 19200, 57600)  # ARIA's CLOSE spray on a silent serial robot
AUTO_BAUD = "auto"  # `baud="auto"`: find the robot's rate, in this order (9600 is the factory rate)
# keep-alive: ARIA re-sends every 500 ms; re-sending once 400 ms have passed keeps every gap
# within 500 ms as long as the link is serviced at least every 100 ms (reader thread: every 50 ms)
REFRESH_S = 0.4
POLL_STEP_S = 0.01  # simulated-time step of a wait that found nothing to read
CLOSE_LINGER_S = 0.2  # after CLOSE, drain the link this long so the robot reads it before we hang up
RATE_WINDOW_S = 1.0
RECONNECT_FIRST_S = 0.5  # back-off of `reconnect`: the first wait, doubled up to the last
RECONNECT_MAX_S = 4.0
POLL_WAIT_S = 0.05  # a back-off wait looks this often whether the robot was closed meanwhile
WMS2 = b"WMS2\r"  # ARIA's radio-modem wake-up, written on serial links before SYNC0
SIMULATOR_NAMES = ("MobileSim", "AMRISim")  # SYNC2 names of the simulators (ARIA: also CONFIG serial "SIM")
SIMULATOR_SERIAL = "SIM"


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
class Sample:
    """The latest good SIP, when it arrived (clock seconds), its sequence number and the odometry."""

    sip: StandardSip
    received_at: float
    seq: int
    odometry: Odometry


@dataclass(frozen=True)
class Truth:
    """A simulator's true pose (SIMSTAT, world frame: SIM_SET_POSE put the robot at its start pose) and
    the odometry of the SIP it came with. AMRISim sends the SIMSTAT just before that SIP, so both are
    the same instant and their difference is the odometry's drift, free of timing."""

    x: float  # m
    y: float  # m
    theta: float  # rad
    received_at: float
    seq: int  # the SIP's sequence number
    odometry: Odometry

    @property
    def drift(self) -> float:
        """Distance (m) of the odometric position from the true one."""
        return math.hypot(self.odometry.x - self.x, self.odometry.y - self.y)


def is_simulator(identity: Identity, config: RobotConfig | None) -> bool:
    """ARIA's test (`ArRobotConnector::getRemoteIsSim`): the name MobileSim (or AMRISim), or serial "SIM"."""
    return identity.name in SIMULATOR_NAMES or (config is not None and config.serial == SIMULATOR_SERIAL)


@dataclass(frozen=True)
class LinkHealth:
    """How the link is doing, for dashboards, the supervisor and the run summary."""

    state: str  # "connecting", "ok", "stale", "reconnecting", "fault", "closed"
    sip_rate_hz: float
    sips: int
    checksum_errors: int
    dropped_bytes: int
    last_sip_age: float | None
    fault: str | None = None


Opener = Callable[..., serial.SerialBase]

_open_robots: "weakref.WeakSet[P3dx]" = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    """On interpreter exit, stop and close every robot still open."""
    for robot in list(_open_robots):
        robot.close()


class P3dx:
    """One P3-DX over one link: connect, read SIPs, command (v, omega), stop, close."""

    def __init__(
        self,
        url: str,
        *,
        baud: int | str = 9600,
        clock: Clock | None = None,
        v_max: float = V_LIMIT,
        w_max: float = W_LIMIT,
        stale_after: float = 0.5,
        hostbaud: bool = True,
        sonar: bool = False,
        threaded: bool | None = None,  # None: threaded unless the clock is simulated (a thread spins on one)
        start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        subclass: str | None = None,
        command_timeout: float | None = 1.0,
        low_latency: bool = False,
        reconnect_for: float | None = None,
        opener: Opener = open_link,
        simulator: bool | None = None,
        place: bool = True,
    ) -> None:
        """`subclass`, if given, is what the robot must report (a p3dx-sh read as p3dx halves the
        odometry). `command_timeout`: with no `set_velocity` for that long the keep-alive sends zero
        instead of the last command, so a dead control thread cannot leave the robot driving.
        `baud="auto"` tries every P3-DX rate on a serial link before the handshake (`self.baud` then
        says which answered). `reconnect_for`: after a link fault (adapter unplugged, socket closed)
        the reader thread calls `reconnect(reconnect_for)` itself; None leaves the fault standing.
        `hostbaud` (serial links only, as ARIA's SwitchToBaudRate 38400): 9600 baud carries a SIP with
        16 sonar readings (89 bytes) in 93 of every 100 ms. `sonar=False` sends SONAR 0 after
        connecting: nothing here reads the sonar, and a SIP without it is 41 bytes.
        `simulator` (None: ask the robot, as ARIA does): a simulator gets SIM_SET_POSE to `start_pose` on
        connect (unless `place` is False: a probe must not move it), so its world is the run's, and
        SIM_STAT 2, so every SIP brings the true pose (`truth`)."""
        for name, value, limit in (("v_max", v_max, V_LIMIT), ("w_max", w_max, W_LIMIT)):
            if not (0.0 < value <= limit):
                raise InputError(f"{name} = {value} is outside (0, {limit}]")
        self.auto_baud = baud == AUTO_BAUD
        if not self.auto_baud and baud not in BAUD_CODES:
            raise InputError(f"baud {baud} is not a P3-DX host rate; allowed: {sorted(BAUD_CODES)} or {AUTO_BAUD!r}")
        self.url = url
        self.baud: int = DISLODGE_BAUDS[0] if self.auto_baud else int(baud)
        self._first_baud = self.baud  # every session starts here: a HOSTBAUD holds for one session only
        self.v_max, self.w_max = float(v_max), float(w_max)
        self.stale_after = float(stale_after)
        self.hostbaud = hostbaud
        self.sonar = sonar
        self.threaded = not (clock is not None and clock.simulated) if threaded is None else threaded
        self.start_pose = start_pose
        self.expected_subclass = subclass
        self.command_timeout = command_timeout
        self.low_latency = low_latency
        self.reconnect_for = reconnect_for
        self.simulator_setting = simulator
        self.place = place
        self.simulator = False  # known after connect
        self._pending_truth: tuple[float, float, float] | None = None
        self._truth: Truth | None = None
        self.reconnects = 0
        self._reconnecting = False
        self._opener = opener
        self._clock: Clock = clock or WallClock()
        self._lock = threading.RLock()
        self._link: serial.SerialBase | None = None
        self._reader = PacketReader()
        self._inbox: deque[Packet] = deque()
        self._thread: threading.Thread | None = None
        self._is_shutdown = False
        self._connected = False
        self._closed = False  # halted: the stop has been sent, nothing moves the robot again
        self._released = False  # closed: the port is let go
        self._estopped = False
        self.fault: BaseException | None = None
        self.identity: Identity | None = None
        self.config: RobotConfig | None = None
        self.params: RobotParams | None = None
        self._odometry: OdometryTracker | None = None
        self._latest: Sample | None = None
        self._sips = 0
        self._sip_times: deque[float] = deque()
        self._command: tuple[int, int] | None = None  # (VEL mm/s, RVEL deg/s) being reflected
        self._rvel_carry = 0.0  # deg/s the last RVEL's rounding left over (see wire_velocity)
        self._commanded_at = 0.0
        self._sent_at = 0.0

    # --- life cycle ----------------------------------------------------------------------------

    def connect(self) -> Identity:
        """ARIA's sequence: SYNC0/1/2 (a stale session is CLOSEd), OPEN, CONFIG, [HOSTBAUD], [SONAR 0],
        ENABLE 1.

        No SETO: like ARIA, odometry is anchored at the first SIP (which the tracker maps to
        `start_pose`), and a SETO racing SIPs already in flight would read as a jump.
        """
        if self._closed:
            raise LinkFault(f"{self.url}: robot was closed; make a new P3dx to reconnect")
        if self._connected:
            raise P3dxError(f"{self.url}: already connected")
        self.identity = self._open_session(self.start_pose)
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
            if self._closed:
                raise LinkFault(f"{self.url}: robot was closed; make a new P3dx to reconnect")
            if self.identity is None:
                raise P3dxError(f"{self.url}: never connected; call connect() first")
            self._reconnecting, self._connected = True, False
            self._command = (0, 0)
            previous, latest = self.identity, self._latest
        if threading.current_thread() is not self._thread:
            self._join_reader()
        self._close_port()
        self._link, self._reader = None, PacketReader()
        self._inbox.clear()
        pose = self.start_pose if latest is None else (latest.odometry.x, latest.odometry.y, latest.odometry.theta)
        deadline, delay = self._clock.now() + within, RECONNECT_FIRST_S
        try:
            while True:
                try:
                    identity = self._open_session(pose, expect=previous)
                    break
                except WrongRobotError as exc:
                    raise LinkFault(str(exc)) from exc
                except (P3dxError, serial.SerialException, OSError) as exc:
                    if self._closed:
                        raise LinkFault(f"{self.url}: closed while reconnecting") from exc
                    if self._clock.now() + delay > deadline:
                        raise LinkFault(f"{self.url}: gave up reconnecting after {within:g} s; last: {exc}") from exc
                    log.info("%s: reconnect failed (%s); again in %.1f s", self.url, exc, delay)
                    self._wait_unless_closed(delay)
                    delay = min(2 * delay, RECONNECT_MAX_S)
        except LinkFault as exc:
            with self._lock:
                self.fault = exc  # what the health shows: why the link is down for good
            log.error("%s: %s", self.url, exc)
            raise
        finally:
            self._reconnecting = False
        with self._lock:
            self.identity, self.fault = identity, None
            self.reconnects += 1
        if threading.current_thread() is not self._thread:
            self._is_shutdown = False
            if self.threaded:
                self._start_reader()
        log.warning("%s: reconnected to %s (reconnect %d)", self.url, identity.name, self.reconnects)
        return identity

    def _open_session(self, start_pose: tuple[float, float, float], expect: Identity | None = None) -> Identity:
        """Open the link and run ARIA's sequence; on any failure tell the robot to CLOSE and let go.

        With `expect`, a robot of another name or subclass is refused right after SYNC2, before OPEN."""
        timeout = 0.0 if not self.threaded else 0.05
        self.baud = self._first_baud
        link = self._opener(self.url, baud=self.baud, timeout=timeout, low_latency=self.low_latency)
        self._link = link
        _open_robots.add(self)
        try:
            if is_serial_device(link):
                self._write(WMS2)
                if self.auto_baud:
                    self._find_baud()
            identity = self._handshake()
            if expect is not None and (identity.name, identity.subclass) != (expect.name, expect.subclass):
                raise WrongRobotError(f"{self.url}: a different robot answered after reconnecting: "
                                      f"{identity.name!r} ({identity.subclass}), was {expect.name!r} ({expect.subclass})")
            self.params = self._params_for(identity)
            self._clock.sleep(CYCLE_S)  # ARIA sleeps one cycle before OPEN
            self._odometry = OdometryTracker(self.params, start_pose)
            self._write(encode_command(Command.OPEN, 1))
            self.config = self._await_config()
            if self.hostbaud and self.config is not None:
                self._switch_baud(self.config)
            if not self.sonar:
                self._write(encode_command(Command.SONAR, 0))
            self._place_in_simulator(identity, start_pose, move=expect is None)
            with self._lock:  # halt() takes the same lock: a robot closed meanwhile is never enabled
                if self._closed:
                    raise LinkFault(f"{self.url}: closed while connecting")
                self._write(encode_command(Command.ENABLE, 1))
                self._connected = True
                self._sent_at = self._clock.now()
        except (serial.SerialException, OSError) as exc:  # the peer hung up mid-sequence: one clear error
            self._abandon()
            raise LinkFault(f"{self.url}: link lost while connecting: {exc}") from exc
        except BaseException:
            self._abandon()
            raise
        return identity

    def _place_in_simulator(self, identity: Identity, start_pose: tuple[float, float, float], move: bool) -> None:
        """A simulator: SIM_SET_POSE to the start pose (first connect only: a reconnect keeps the robot
        where it is), then SIM_STAT 2. Odometry is untouched, so the first SIP still anchors at the start."""
        setting = self.simulator_setting
        self.simulator = is_simulator(identity, self.config) if setting is None else setting
        if not self.simulator:
            return
        if move and self.place:
            placed = SimPose.from_si(*start_pose)
            self._write(encode_sim_set_pose(placed))
            if self._odometry is not None:  # the wire has 1 mm and 1 degree: anchor the odometry where it really is
                self._odometry.start_pose = placed.to_si()
        self._write(encode_command(Command.SIM_STAT, SIMSTAT_EVERY_SIP))

    def _wait_unless_closed(self, seconds: float) -> None:
        until = self._clock.now() + seconds
        while not self._closed and self._clock.now() < until:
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
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._is_shutdown = True
            self._command = (0, 0)
            link, was_connected = self._link, self._connected
        if link is not None and was_connected:
            try:  # even after a reader fault: the write side may still reach the robot
                self._write(
                    encode_command(Command.VEL, 0),
                    encode_command(Command.RVEL, 0),
                    encode_command(Command.ENABLE, 0),
                    encode_command(Command.CLOSE, 1),
                )
            except Exception as exc:  # noqa: BLE001 - a stop must not raise
                log.warning("%s: could not send the closing commands: %s", self.url, exc)

    def close(self) -> None:
        """`halt()`, then let the robot read it and close the port. Latched, idempotent, never raises."""
        with self._lock:
            if self._released:
                return
            self._released = True
            link, was_connected = self._link, self._connected
        self.halt()
        self._join_reader()
        if link is not None and was_connected and self.fault is None:
            self._linger()
        self._close_port()

    def __enter__(self) -> "P3dx":
        if not self._connected:
            self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- commands ------------------------------------------------------------------------------

    def set_velocity(self, v: float, omega: float) -> tuple[float, float]:
        """Command (v m/s, omega rad/s) through THE clamp; returns what was actually sent (SI).

        After `e_stop()` only zero is sent. The command is re-sent by the keep-alive until replaced.
        """
        v_c, w_c = clamp_velocity(v, omega, self.v_max, self.w_max)
        with self._lock:
            self._check_usable()
            if self._estopped:
                v_c, w_c = 0.0, 0.0
            vel, rvel, self._rvel_carry = wire_velocity(v_c, w_c, self.w_max, self._rvel_carry)
            command = self._command = (vel, rvel)
            self._commanded_at = self._clock.now()
            self._send_command(command)
        return command[0] / 1000.0, math.radians(command[1])

    def stop(self) -> None:
        """VEL 0, RVEL 0 (what ARIA's `stop()` sends); not latched."""
        self.set_velocity(0.0, 0.0)

    def e_stop(self) -> bool:
        """E_STOP, VEL 0, RVEL 0, ENABLE 0, latched: later commands only send zero.

        Never raises; returns whether the packets were written.
        """
        with self._lock:
            self._estopped = True
            self._command = (0, 0)
            if self._link is None or self._closed:
                return False
            try:
                self._write(
                    encode_command(Command.E_STOP),
                    encode_command(Command.VEL, 0),
                    encode_command(Command.RVEL, 0),
                    encode_command(Command.ENABLE, 0),
                )
            except Exception as exc:  # noqa: BLE001 - an emergency stop reports, it does not raise
                self._set_fault(exc)
                return False
        return True

    @property
    def estopped(self) -> bool:
        return self._estopped

    # --- reading -------------------------------------------------------------------------------

    def poll(self) -> Sample | None:
        """Read what is available, decode it, keep the robot alive; returns the latest sample.

        The reader thread runs exactly this; with `threaded=False` the caller calls it every tick.
        """
        with self._lock:
            self._check_usable()
        if self.threaded:
            return self._latest
        try:
            self._service()
        except Exception as exc:
            self._set_fault(exc)
            raise LinkFault(f"{self.url}: link fault: {exc}") from exc
        return self._latest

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
        return self._latest

    @property
    def truth(self) -> Truth | None:
        """The latest true pose from a simulator (None for a real robot, or before the first SIMSTAT)."""
        return self._truth

    @property
    def stale(self) -> bool:
        """No good SIP within `stale_after` seconds of the injected clock."""
        latest = self._latest
        return latest is None or self._clock.now() - latest.received_at > self.stale_after

    @property
    def health(self) -> LinkHealth:
        now = self._clock.now()
        with self._lock:
            latest, stats = self._latest, self._reader.stats
            if self._reconnecting:
                state = "reconnecting"
            elif self.fault is not None:
                state = "fault"
            elif self._closed:
                state = "closed"
            elif not self._connected:
                state = "connecting"
            else:
                state = "stale" if self.stale else "ok"
            return LinkHealth(
                state=state,
                sip_rate_hz=self._sip_rate(now),
                sips=self._sips,
                checksum_errors=stats.bad_checksum,
                dropped_bytes=stats.garbage_bytes,
                last_sip_age=None if latest is None else now - latest.received_at,
                fault=None if self.fault is None else f"{type(self.fault).__name__}: {self.fault}",
            )

    # --- the one read path (thread and poll) ---------------------------------------------------

    def _run(self) -> None:
        while not self._is_shutdown:
            try:
                self._service()
            except Exception as exc:  # noqa: BLE001 - a dead reader becomes a visible fault
                if self._is_shutdown:
                    return
                self._set_fault(exc)
                if self.reconnect_for is None:
                    return
                try:
                    self.reconnect(self.reconnect_for)
                except P3dxError:
                    return  # gave up: the fault stands

    def _service(self) -> None:
        """Handle queued packets, read and handle what has arrived, then keep the robot alive."""
        while self._inbox:
            self._handle(self._inbox.popleft())
        for packet in self._read_packets():
            self._handle(packet)
        self._reflect_state()

    def _read_packets(self) -> list[Packet]:
        link = self._link
        assert link is not None
        chunk = link.read(link.in_waiting or 1)
        return self._reader.feed(chunk, self._clock.now()) if chunk else []

    def _handle(self, packet: Packet) -> None:
        if packet.id in SIP_TYPES:
            try:
                sip = decode_sip(packet)
            except CodecError as exc:
                log.debug("%s: undecodable SIP: %s", self.url, exc)
                return
            assert self._odometry is not None
            odometry = self._odometry.update(sip)
            now = self._clock.now()
            with self._lock:
                self._sips += 1
                self._latest = Sample(sip, now, self._sips, odometry)
                if self._pending_truth is not None:
                    self._truth = Truth(*self._pending_truth, now, self._sips, odometry)
                    self._pending_truth = None
                self._sip_times.append(now)
                while self._sip_times and self._sip_times[0] < now - RATE_WINDOW_S:
                    self._sip_times.popleft()
        elif packet.id == PacketType.CONFIG:
            self.config = decode_config(packet)
        elif packet.id == PacketType.SIMSTAT:
            try:
                self._pending_truth = decode_simstat(packet).pose.to_si()  # the next SIP's instant
            except CodecError as exc:
                log.debug("%s: undecodable SIMSTAT: %s", self.url, exc)

    def _reflect_state(self) -> None:
        """ARIA's state reflector: re-send the command (or PULSE) so no gap exceeds 500 ms."""
        now = self._clock.now()
        with self._lock:
            if self._closed or not self._connected or now - self._sent_at < REFRESH_S:
                return
            command = self._command
            if command is not None and self.command_timeout is not None:
                if command != (0, 0) and now - self._commanded_at > self.command_timeout:
                    log.warning("%s: no velocity command for %.1f s; sending zero", self.url, self.command_timeout)
                    command = self._command = (0, 0)
            if command is None:
                self._write(encode_command(Command.PULSE))
            else:
                self._send_command(command)

    def _sip_rate(self, now: float) -> float:
        times = self._sip_times
        if len(times) < 2 or now - times[-1] > self.stale_after:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0]) if times[-1] > times[0] else 0.0

    # --- connect steps -------------------------------------------------------------------------

    def _handshake(self) -> Identity:
        """SYNC0/1/2 with ARIA's 1 s per step, restart on a wrong reply, CLOSE a stale session."""
        step, attempts, silences = 0, 0, 0
        heard: list[str] = []
        while attempts < SYNC_MAX_ATTEMPTS:
            attempts += 1
            self._write(encode_command(step))
            packet = self._next_packet(SYNC_REPLY_S)
            if packet is None:
                silences += 1
                if silences >= SYNC_SILENT_TRIES:
                    break
                self._dislodge(silences)
                step = 0
                continue
            silences = 0
            if packet.id in SIP_TYPES:
                heard.append("SIPs of a previous session (closed it)")
                self._close_stale_session()
                step = 0
            elif packet.id == step:
                if step == 2:
                    return decode_identity(packet)
                step += 1
            else:
                heard.append(f"packet 0x{packet.id:02X} while syncing {step}")
                if packet.id == 0xFF:
                    self._flush_input()
                step = 0
        where = f"{self.url} at {self.baud} baud"
        if not heard and self._reader.stats.packets == 0:
            noise = self._reader.stats.garbage_bytes
            heard_what = f"{noise} bytes of noise heard: wrong baud rate?" if noise else "nothing heard"
            if self.url.startswith("socket://"):  # a TCP peer that accepts and never answers
                where, heard_what = self.url, f"{heard_what}; {ONE_CLIENT_HINT}"
            raise HandshakeError(
                f"no robot responding on {where} (no reply to SYNC0 in {SYNC_SILENT_TRIES} tries of "
                f"{SYNC_REPLY_S:g} s; {heard_what})"
            )
        last = heard[-1] if heard else "silence"
        raise HandshakeError(f"handshake with {where} failed after {attempts} attempts; last heard: {last}")

    def _find_baud(self) -> None:
        """`baud="auto"`: SYNC0 at each rate until something decodes (its echo, or a stale session's SIPs).

        A stale session may run at a rate a HOSTBAUD set; CLOSE returns the robot to its FLASH rate,
        so after closing one the sweep starts again. A silent sweep is followed by ARIA's CLOSE at
        every rate and one more sweep. At most three sweeps of 5 s.
        """
        closed_stale, dislodged, noise = False, False, 0
        for _sweep in range(3):  # at most: a silent sweep, the CLOSE spray, a stale session closed
            for baud in DISLODGE_BAUDS:
                self._set_rate(baud)
                self._flush_input()
                self._write(encode_command(0))
                packet = self._next_packet(SYNC_REPLY_S)
                noise += self._reader.stats.garbage_bytes
                if packet is None:
                    continue
                if packet.id in SIP_TYPES and not closed_stale:
                    self._close_stale_session()
                    closed_stale = True
                    break
                log.info("%s: the robot answers at %d baud", self.url, baud)
                self._flush_input()
                return
            else:
                if dislodged:
                    break
                self._dislodge(2)
                dislodged = True
        raise HandshakeError(
            f"no robot responding on {self.url} at any of {', '.join(map(str, DISLODGE_BAUDS))} baud "
            f"(no reply to SYNC0 within {SYNC_REPLY_S:g} s at each, twice; "
            f"{f'{noise} bytes of noise heard' if noise else 'nothing heard'})"
        )

    def _set_rate(self, baud: int) -> None:
        """Change the link's rate once what was written has left at the old one (tcdrain)."""
        link = self._link
        assert link is not None
        link.flush()
        link.baudrate = self.baud = baud

    def _close_stale_session(self) -> None:
        """A robot still streaming for a dead client: CLOSE it once, drop what comes for 2 cycles.

        ARIA re-sends CLOSE for every SIP in those 2 cycles, but those SIPs were mostly in flight
        already, and a CLOSE that lands after the robot returned to NOSYNC reads as SYNC2 to a
        firmware that only looks at the command byte. If the stream goes on, the next SYNC0 meets a
        SIP again and this runs again (bounded by the handshake's attempts).
        """
        self._write(encode_command(Command.CLOSE, 1))
        deadline = self._clock.now() + STALE_CLOSE_S
        while self._next_packet(deadline - self._clock.now()) is not None:
            pass
        self._flush_input()

    def _dislodge(self, silences: int) -> None:
        """ARIA on a silent robot: CLOSE at every baud (serial, 2nd silence), then OPEN (3rd on)."""
        link = self._link
        assert link is not None
        if silences == 2 and is_serial_device(link):
            for baud in DISLODGE_BAUDS:
                link.flush()  # each CLOSE leaves at its own rate
                link.baudrate = baud
                self._write(encode_command(Command.CLOSE, 1))
            link.flush()
            link.baudrate = self.baud
        elif silences >= 3:
            self._write(encode_command(Command.OPEN, 1))

    def _params_for(self, identity: Identity) -> RobotParams:
        try:
            params = params_for(identity.subclass)
        except InputError as exc:
            raise HandshakeError(f"{self.url}: robot {identity.name!r}: {exc}") from exc
        if self.expected_subclass is not None and params.subclass != self.expected_subclass.strip().lower():
            raise HandshakeError(
                f"{self.url}: robot {identity.name!r} reports subclass {identity.subclass!r}, "
                f"the configuration expects {self.expected_subclass!r}"
            )
        return params

    def _await_config(self) -> RobotConfig | None:
        """CONFIG 1, re-sent every 200 ms, until the 0x20 packet or 1 s after OPEN (it is optional)."""
        start = self._clock.now()
        deadline = start + CONFIG_WAIT_S
        asked = start - CONFIG_RESEND_S
        while (now := self._clock.now()) < deadline:
            if now - asked >= CONFIG_RESEND_S - 1e-9:  # a float shy of 0.2 would spin without idling
                self._write(encode_command(Command.CONFIG, 1))
                asked = now
            packet = self._next_packet(min(deadline, asked + CONFIG_RESEND_S) - now)
            if packet is None:
                continue
            if packet.id == PacketType.CONFIG:
                return decode_config(packet)
            self._handle(packet)
        log.info("%s: no CONFIG packet within %.0f ms; continuing without it", self.url, CONFIG_WAIT_S * 1000)
        return None

    def _switch_baud(self, config: RobotConfig) -> None:
        """HOSTBAUD to 38400 (serial, CONFIG ResetBaud == 2); any packet within 900 ms confirms it."""
        link = self._link
        assert link is not None
        if not is_serial_device(link) or config.reset_baud != 2 or self.baud >= SWITCH_BAUD:
            return
        self._flush_input()
        self._write(encode_command(Command.HOSTBAUD, BAUD_CODES[SWITCH_BAUD]))
        link.flush()  # tcdrain: the command must leave at the old rate before the UART changes it
        self._clock.sleep(BAUD_SETTLE_S)
        link.baudrate = SWITCH_BAUD
        self._clock.sleep(0.01)
        deadline = self._clock.now() + BAUD_VERIFY_S
        while self._clock.now() < deadline:
            self._write(encode_command(Command.PULSE))
            packet = self._next_packet(min(CYCLE_S, deadline - self._clock.now()))
            if packet is not None:
                self._inbox.appendleft(packet)
                self.baud = SWITCH_BAUD
                return
        log.warning("%s: controller did not switch to %d baud; staying at %d", self.url, SWITCH_BAUD, self.baud)
        link.baudrate = self.baud
        self._flush_input()

    def _next_packet(self, timeout: float) -> Packet | None:
        """The next packet within `timeout` clock seconds, or None."""
        deadline = self._clock.now() + max(timeout, 0.0)
        while True:
            if self._inbox:
                return self._inbox.popleft()
            packets = self._read_packets()
            if packets:
                self._inbox.extend(packets)
                continue
            if self._clock.now() >= deadline:
                return None
            self._idle()

    def _idle(self) -> None:
        """Let time pass after an empty read: a blocking read already waited on a wall clock."""
        link = self._link
        if self._clock.simulated or link is None or not link.timeout:
            self._clock.sleep(POLL_STEP_S)

    def _flush_input(self) -> None:
        self._inbox.clear()
        while self._read_packets():
            pass
        self._reader.reset()

    # --- writing, faults, shutdown -------------------------------------------------------------

    def _send_command(self, command: tuple[int, int]) -> None:
        self._write(encode_command(Command.VEL, command[0]), encode_command(Command.RVEL, command[1]))

    def _write(self, *packets: bytes) -> None:
        """Write whole packets in one `write()` under the lock (ARIA drops a packet split by 100 ms)."""
        with self._lock:
            link = self._link
            if link is None:
                raise LinkFault(f"{self.url}: link is not open")
            link.write(b"".join(packets))
            self._sent_at = self._clock.now()

    def _check_usable(self) -> None:
        if self._reconnecting:
            raise LinkFault(f"{self.url}: reconnecting after a link fault: {self.fault}")
        if self.fault is not None:
            raise LinkFault(f"{self.url}: link fault: {self.fault}") from self.fault
        if self._closed:
            raise LinkFault(f"{self.url}: robot link is closed")
        if not self._connected:
            raise LinkFault(f"{self.url}: not connected; call connect() first")

    def _set_fault(self, exc: BaseException) -> None:
        with self._lock:
            if self.fault is None:
                self.fault = exc
                log.error("%s: link fault: %s", self.url, exc)

    def _join_reader(self) -> None:
        self._is_shutdown = True
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)

    def _linger(self) -> None:
        """Give the robot time to read CLOSE (an in-process emulator steps on our clock)."""
        deadline = self._clock.now() + CLOSE_LINGER_S
        try:
            while self._next_packet(deadline - self._clock.now()) is not None:
                pass
        except Exception:  # noqa: BLE001 - the robot hanging up after CLOSE is expected
            pass

    def _abandon(self) -> None:
        """A failed connect: tell a robot that may be half open to CLOSE, then let the port go."""
        try:
            self._write(encode_command(Command.CLOSE, 1))
        except Exception:  # noqa: BLE001
            pass
        self._close_port()
        self._link = None
        self._inbox.clear()
        self._reader = PacketReader()

    def _close_port(self) -> None:
        link = self._link
        if link is not None:
            try:
                link.close()
            except Exception as exc:  # noqa: BLE001
                log.debug("%s: closing the port: %s", self.url, exc)
        _open_robots.discard(self)

