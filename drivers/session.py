"""ARIA's connect sequence over a small packet link: what a robot is and how to talk to it.

`connect_session` runs SYNC0/1/2 (auto-baud, a stale session CLOSEd, a silent robot dislodged), OPEN
(again until SIPs flow), CONFIG, [HOSTBAUD], [SONAR 0] and a simulator's placement, and returns a `Session`: identity, params,
CONFIG, the baud in use, whether it is a simulator. ENABLE is left to the caller, which must check
under its own lock that it was not stopped meanwhile. Packets that are not the sequence's business
(SIPs after OPEN, SIMSTATs) stay queued on the `PacketLink` for whoever runs the link next.
Every wait reads the injected clock, so the sequence runs in lock-step against an in-process emulator.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from dataclasses import dataclass

import serial

from drivers.clock import Clock
from drivers.errors import HandshakeError, InputError, WrongRobotError
from drivers.link import ONE_CLIENT_HINT, is_serial_device
from drivers.params import RobotParams, params_for
from drivers.sip import (
    BAUD_CODES,
    SIMSTAT_EVERY_SIP,
    SIP_TYPES,
    Command,
    ConfigPacket,
    Identity,
    Packet,
    PacketReader,
    PacketType,
    SimPose,
    decode_config,
    decode_identity,
    encode_command,
    encode_sim_set_pose,
)

log = logging.getLogger(__name__)

# ARIA's connect timing (`ArRobot::asyncConnectHandler`, defaults of the `ArRobot` constructor)
CYCLE_S = 0.1
SYNC_REPLY_S = 1.0  # wait for each SYNC reply
SYNC_SILENT_TRIES = 6  # ARIA: "no robot responding" when noPacketCount > 5
SYNC_MAX_ATTEMPTS = 50  # ARIA: "Failed to connect to robot" after 50 attempts
STALE_CLOSE_S = 0.2  # after a stale SIP, CLOSE every SIP seen for 2 cycles
CONFIG_WAIT_S = 1.0  # the CONFIG packet is optional: wait at most 1 s after OPEN
CONFIG_RESEND_S = 0.2
OPEN_RESEND_S = 0.3  # OPEN's answer is the SIP stream (one every 100 ms): none this long, OPEN again
OPEN_WAIT_S = 2.0  # and give up re-sending this long after the first OPEN (the caller's wait for SIPs says so)
SWITCH_BAUD = 38400  # P3-DX `SwitchToBaudRate`
BAUD_VERIFY_S = 0.9
BAUD_SETTLE_S = 0.05  # after HOSTBAUD has left, before our UART changes rate: the robot switches first
DISLODGE_BAUDS = (9600, 38400, 115200, 19200, 57600)  # ARIA's CLOSE spray on a silent serial robot
AUTO_BAUD = "auto"  # `baud="auto"`: find the robot's rate, in this order (9600 is the factory rate)
POLL_STEP_S = 0.01  # simulated-time step of a wait that found nothing to read
WMS2 = b"WMS2\r"  # ARIA's radio-modem wake-up, written on serial links before SYNC0
SIMULATOR_NAMES = ("MobileSim", "AMRISim")  # SYNC2 names of the simulators (ARIA: also CONFIG serial "SIM")
SIMULATOR_SERIAL = "SIM"

Pose = tuple[float, float, float]


def is_simulator(identity: Identity, config: ConfigPacket | None) -> bool:
    """ARIA's test (`ArRobotConnector::getRemoteIsSim`): the name MobileSim (or AMRISim), or serial "SIM"."""
    return identity.name in SIMULATOR_NAMES or (config is not None and config.serial == SIMULATOR_SERIAL)


class PacketLink:
    """Whole packets over one open serial object: write them, read the next one within a timeout.

    `lock` is the owner's: a write (and `sent_at`, which the keep-alive reads) happens under it, so a
    control thread's command and the reader thread's keep-alive never interleave on the wire.
    """

    def __init__(self, port: serial.SerialBase, clock: Clock, url: str, baud: int,
                 lock: threading.RLock | None = None) -> None:
        self.port, self.url, self.baud = port, url, baud
        self.reader = PacketReader()
        self.inbox: deque[Packet] = deque()  # read but not yet handled
        self.sent_at = 0.0
        self.clock = clock
        self._lock = lock or threading.RLock()

    def write(self, *packets: bytes) -> None:
        """Write whole packets in one `write()` (ARIA drops a packet split by 100 ms)."""
        with self._lock:
            self.port.write(b"".join(packets))
            self.sent_at = self.clock.now()

    def read_packets(self) -> list[Packet]:
        """What has arrived, framed (may block for the port's read timeout)."""
        chunk = self.port.read(self.port.in_waiting or 1)
        return self.reader.feed(chunk, self.clock.now()) if chunk else []

    def next_packet(self, timeout: float) -> Packet | None:
        """The next packet (queued first) within `timeout` clock seconds, or None."""
        deadline = self.clock.now() + max(timeout, 0.0)
        while True:
            if self.inbox:
                return self.inbox.popleft()
            packets = self.read_packets()
            if packets:
                self.inbox.extend(packets)
                continue
            if self.clock.now() >= deadline:
                return None
            self._idle()

    def flush_input(self) -> None:
        """Drop everything queued, readable now, or half framed."""
        self.inbox.clear()
        while self.read_packets():
            pass
        self.reader.reset()

    def set_rate(self, baud: int) -> None:
        """Change the port's rate once what was written has left at the old one (tcdrain)."""
        self.port.flush()
        self.port.baudrate = self.baud = baud

    def close(self) -> None:
        self.port.close()

    def _idle(self) -> None:
        """Let time pass after an empty read: a blocking read already waited on a wall clock."""
        if self.clock.simulated or not self.port.timeout:
            self.clock.sleep(POLL_STEP_S)


@dataclass(frozen=True)
class Session:
    """An OPEN robot, not yet ENABLEd: who it is and how the link to it is set up."""

    identity: Identity
    params: RobotParams
    config: ConfigPacket | None  # None: the robot sent no CONFIG within 1 s (it is optional)
    baud: int  # the rate in use (after auto-baud and HOSTBAUD)
    simulator: bool
    placed: Pose | None  # where SIM_SET_POSE put a simulator (to the wire's 1 mm, 1 degree), if it did


def connect_session(
    link: PacketLink,
    *,
    auto_baud: bool = False,
    hostbaud: bool = True,
    sonar: bool = False,
    subclass: str | None = None,
    expect: Identity | None = None,
    simulator: bool | None = None,
    place_at: Pose | None = None,
) -> Session:
    """ARIA's sequence up to (not including) ENABLE 1.

    `subclass`: what the robot must report; `expect`: a reconnect's robot, refused if another name or
    subclass answers (right after SYNC2, before OPEN). `simulator` None asks the robot (ARIA's test);
    a simulator is placed at `place_at` (None: left where it is) and gets SIM_STAT 2.
    The link's owner closes it when this raises.
    """
    if is_serial_device(link.port):
        link.write(WMS2)
        if auto_baud:
            _find_baud(link)
    identity = _handshake(link)
    if expect is not None and (identity.name, identity.subclass) != (expect.name, expect.subclass):
        raise WrongRobotError(f"{link.url}: a different robot answered after reconnecting: "
                              f"{identity.name!r} ({identity.subclass}), was {expect.name!r} ({expect.subclass})")
    params = _params_for(link.url, identity, subclass)
    link.clock.sleep(CYCLE_S)  # ARIA sleeps one cycle before OPEN
    opened_at = link.clock.now()
    link.write(encode_command(Command.OPEN, 1))
    config = _await_config(link)
    # a serial line can lose OPEN (TCP cannot): wait for SIPs, re-sending it; only SIPs can tell whether a
    # HOSTBAUD switch took, so it comes after them
    if is_serial_device(link.port) and _await_sips(link, opened_at) and hostbaud and config is not None:
        _switch_baud(link, config)
    if not sonar:
        link.write(encode_command(Command.SONAR, 0))
    sim = is_simulator(identity, config) if simulator is None else simulator
    placed = _place_in_simulator(link, place_at) if sim else None
    return Session(identity, params, config, link.baud, sim, placed)


def _handshake(link: PacketLink) -> Identity:
    """SYNC0/1/2 with ARIA's 1 s per step, restart on a wrong reply, CLOSE a stale session."""
    step, attempts, silences = 0, 0, 0
    heard: list[str] = []
    while attempts < SYNC_MAX_ATTEMPTS:
        attempts += 1
        link.write(encode_command(step))
        packet = link.next_packet(SYNC_REPLY_S)
        if packet is None:
            silences += 1
            if silences >= SYNC_SILENT_TRIES:
                break
            _dislodge(link, silences)
            step = 0
            continue
        silences = 0
        if packet.id in SIP_TYPES:
            heard.append("SIPs of a previous session (closed it)")
            _close_stale_session(link)
            step = 0
        elif packet.id == step:
            if step == 2:
                return decode_identity(packet)
            step += 1
        else:
            heard.append(f"packet 0x{packet.id:02X} while syncing {step}")
            if packet.id == 0xFF:
                link.flush_input()
            step = 0
    where = f"{link.url} at {link.baud} baud"
    if not heard and link.reader.stats.packets == 0:
        noise = link.reader.stats.garbage_bytes
        heard_what = f"{noise} bytes of noise heard: wrong baud rate?" if noise else "nothing heard"
        if link.url.startswith("socket://"):  # a TCP peer that accepts and never answers
            where, heard_what = link.url, f"{heard_what}; {ONE_CLIENT_HINT}"
        raise HandshakeError(
            f"no robot responding on {where} (no reply to SYNC0 in {SYNC_SILENT_TRIES} tries of "
            f"{SYNC_REPLY_S:g} s; {heard_what})"
        )
    last = heard[-1] if heard else "silence"
    raise HandshakeError(f"handshake with {where} failed after {attempts} attempts; last heard: {last}")


def _find_baud(link: PacketLink) -> None:
    """`baud="auto"`: SYNC0 at each rate until something decodes (its echo, or a stale session's SIPs).

    A stale session may run at a rate a HOSTBAUD set; CLOSE returns the robot to its FLASH rate,
    so after closing one the sweep starts again. A silent sweep is followed by ARIA's CLOSE at
    every rate and one more sweep. At most three sweeps of 5 s.
    """
    closed_stale, dislodged, noise = False, False, 0
    for _sweep in range(3):  # at most: a silent sweep, the CLOSE spray, a stale session closed
        for baud in DISLODGE_BAUDS:
            link.set_rate(baud)
            link.flush_input()
            link.write(encode_command(0))
            packet = link.next_packet(SYNC_REPLY_S)
            noise += link.reader.stats.garbage_bytes
            if packet is None:
                continue
            if packet.id in SIP_TYPES and not closed_stale:
                _close_stale_session(link)
                closed_stale = True
                break
            log.info("%s: the robot answers at %d baud", link.url, baud)
            link.flush_input()
            return
        else:
            if dislodged:
                break
            _dislodge(link, 2)
            dislodged = True
    raise HandshakeError(
        f"no robot responding on {link.url} at any of {', '.join(map(str, DISLODGE_BAUDS))} baud "
        f"(no reply to SYNC0 within {SYNC_REPLY_S:g} s at each, twice; "
        f"{f'{noise} bytes of noise heard' if noise else 'nothing heard'})"
    )


def _close_stale_session(link: PacketLink) -> None:
    """A robot still streaming for a dead client: CLOSE it once, drop what comes for 2 cycles.

    ARIA re-sends CLOSE for every SIP in those 2 cycles, but those SIPs were mostly in flight
    already, and a CLOSE that lands after the robot returned to NOSYNC reads as SYNC2 to a
    firmware that only looks at the command byte. If the stream goes on, the next SYNC0 meets a
    SIP again and this runs again (bounded by the handshake's attempts).
    """
    link.write(encode_command(Command.CLOSE, 1))
    deadline = link.clock.now() + STALE_CLOSE_S
    while link.next_packet(deadline - link.clock.now()) is not None:
        pass
    link.flush_input()


def _dislodge(link: PacketLink, silences: int) -> None:
    """ARIA on a silent robot: CLOSE at every baud (serial, 2nd silence), then OPEN (3rd on)."""
    port = link.port
    if silences == 2 and is_serial_device(port):
        for baud in DISLODGE_BAUDS:
            port.flush()  # each CLOSE leaves at its own rate
            port.baudrate = baud
            link.write(encode_command(Command.CLOSE, 1))
        port.flush()
        port.baudrate = link.baud
    elif silences >= 3:
        link.write(encode_command(Command.OPEN, 1))


def _params_for(url: str, identity: Identity, expected_subclass: str | None) -> RobotParams:
    try:
        params = params_for(identity.subclass)
    except InputError as exc:
        raise HandshakeError(f"{url}: robot {identity.name!r}: {exc}") from exc
    if expected_subclass is not None and params.subclass != expected_subclass.strip().lower():
        raise HandshakeError(
            f"{url}: robot {identity.name!r} reports subclass {identity.subclass!r}, "
            f"the configuration expects {expected_subclass!r}"
        )
    return params


def _await_config(link: PacketLink) -> ConfigPacket | None:
    """CONFIG 1, re-sent every 200 ms, until the 0x20 packet or 1 s after OPEN (it is optional).

    Other packets (the first SIPs) stay queued, in order, for the running link."""
    clock = link.clock
    start = clock.now()
    deadline = start + CONFIG_WAIT_S
    asked = start - CONFIG_RESEND_S
    held: list[Packet] = []
    try:
        while (now := clock.now()) < deadline:
            if now - asked >= CONFIG_RESEND_S - 1e-9:  # a float shy of 0.2 would spin without idling
                link.write(encode_command(Command.CONFIG, 1))
                asked = now
            packet = link.next_packet(min(deadline, asked + CONFIG_RESEND_S) - now)
            if packet is None:
                continue
            if packet.id == PacketType.CONFIG:
                return decode_config(packet)
            held.append(packet)
    finally:
        link.inbox.extendleft(reversed(held))
    log.info("%s: no CONFIG packet within %.0f ms; continuing without it", link.url, CONFIG_WAIT_S * 1000)
    return None


def _await_sips(link: PacketLink, opened_at: float) -> bool:
    """Whether SIPs flow: OPEN again every `OPEN_RESEND_S` without one (a line may lose OPEN; an open
    robot ignores another), for up to `OPEN_WAIT_S` after the first. The packets stay queued."""
    clock, held = link.clock, list(link.inbox)
    link.inbox.clear()
    sent, deadline = opened_at, opened_at + OPEN_WAIT_S
    try:
        while not any(p.id in SIP_TYPES for p in held):
            now = clock.now()
            if now >= deadline:
                log.warning("%s: no SIP within %.1f s of OPEN", link.url, OPEN_WAIT_S)
                return False
            if now - sent >= OPEN_RESEND_S - 1e-9:
                log.info("%s: no SIP %.1f s after OPEN; OPEN again", link.url, now - sent)
                link.write(encode_command(Command.OPEN, 1))
                sent = now
            packet = link.next_packet(min(deadline, sent + OPEN_RESEND_S) - now)
            if packet is not None:
                held.append(packet)
        return True
    finally:
        link.inbox.extendleft(reversed(held))


def _switch_baud(link: PacketLink, config: ConfigPacket) -> None:
    """HOSTBAUD to 38400 (serial, CONFIG ResetBaud == 2); any packet within 900 ms confirms it."""
    port, clock = link.port, link.clock
    if not is_serial_device(port) or config.reset_baud != 2 or link.baud >= SWITCH_BAUD:
        return
    kept = list(link.inbox)  # the first SIPs: for the running link, not noise of the old rate
    link.flush_input()
    link.write(encode_command(Command.HOSTBAUD, BAUD_CODES[SWITCH_BAUD]))
    port.flush()  # tcdrain: the command must leave at the old rate before the UART changes it
    clock.sleep(BAUD_SETTLE_S)
    port.baudrate = SWITCH_BAUD
    clock.sleep(0.01)
    deadline = clock.now() + BAUD_VERIFY_S
    while clock.now() < deadline:
        link.write(encode_command(Command.PULSE))
        packet = link.next_packet(min(CYCLE_S, deadline - clock.now()))
        if packet is not None:
            link.inbox.appendleft(packet)
            link.inbox.extendleft(reversed(kept))
            link.baud = SWITCH_BAUD
            return
    log.warning("%s: controller did not switch to %d baud; staying at %d", link.url, SWITCH_BAUD, link.baud)
    port.baudrate = link.baud
    link.flush_input()
    link.inbox.extend(kept)


def _place_in_simulator(link: PacketLink, place_at: Pose | None) -> Pose | None:
    """SIM_SET_POSE to `place_at` (if given), then SIM_STAT 2; returns the pose as the wire carried it."""
    placed = None
    if place_at is not None:
        pose = SimPose.from_si(*place_at)
        link.write(encode_sim_set_pose(pose))
        placed = pose.to_si()
    link.write(encode_command(Command.SIM_STAT, SIMSTAT_EVERY_SIP))
    return placed

