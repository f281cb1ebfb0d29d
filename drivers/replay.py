"""Replay a wire capture without a robot: its robot-to-host bytes through the driver's codec and
odometry, as `P3dx` uses them.

This is the regression path from hardware: a session recorded on a robot (or AMRISim) becomes a test
that the driver still decodes what it decoded then. `replay_sips` mirrors `P3dx._handle` (SIPs in
order through one `OdometryTracker`, a SIMSTAT belonging to the SIP after it, a new session after a
SYNC2 continuing from the last pose as `reconnect` does); `replay_filter` mirrors the run loop's
`_read_all`/`predict` at the run's tick times when they are known.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.capture import Capture
from drivers.errors import InputError
from drivers.odometry import Odometry, OdometryTracker
from drivers.params import params_for
from drivers.sip import (
    SIP_TYPES,
    CodecError,
    ConfigPacket,
    Identity,
    PacketReader,
    PacketType,
    ReaderStats,
    StandardSip,
    decode_config,
    decode_identity,
    decode_simstat,
    decode_sip,
)


@dataclass(frozen=True)
class ReplayedSip:
    """One SIP as the driver decoded it: when it was read, its sequence number, the world-frame odometry."""

    t: float
    seq: int
    sip: StandardSip
    odometry: Odometry
    truth: tuple[float, float, float] | None = None  # a simulator's true pose (x m, y m, theta rad)


@dataclass
class Replay:
    identity: Identity | None = None
    config: ConfigPacket | None = None
    sips: list[ReplayedSip] = field(default_factory=list)
    sessions: int = 0
    stats: ReaderStats = field(default_factory=ReaderStats)


def replay_sips(capture: Capture, start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                subclass: str | None = None) -> Replay:
    """Every SIP of the capture's robot-to-host bytes, decoded and integrated as the driver does.

    SIPs before the first SYNC2 reply belong to a previous client's session (the driver closes it, it
    does not count them) unless the capture holds no handshake at all (it began mid-session)."""
    reader = PacketReader()
    packets = [(chunk.t, p) for chunk in capture.received() for p in reader.feed(chunk.data)]
    out = Replay(stats=reader.stats)
    handshake = any(p.id == PacketType.SYNC2 for _, p in packets)
    tracker: OdometryTracker | None = None
    pose, pending = start_pose, None
    try:
        for t, packet in packets:
            if packet.id == PacketType.SYNC2:
                out.identity, out.sessions = decode_identity(packet), out.sessions + 1
                tracker = OdometryTracker(params_for(subclass or out.identity.subclass), pose)
            elif packet.id == PacketType.CONFIG:
                out.config = decode_config(packet)
            elif packet.id == PacketType.SIMSTAT:
                pending = decode_simstat(packet).pose.to_si()
            elif packet.id in SIP_TYPES:
                if tracker is None:
                    if handshake:
                        continue  # a stale session's SIPs, before our SYNC2
                    tracker = OdometryTracker(params_for(subclass or "p3dx"), pose)
                try:
                    sip = decode_sip(packet)
                except CodecError:
                    continue  # the driver skips an undecodable SIP too
                odometry = tracker.update(sip)
                pose = (odometry.x, odometry.y, odometry.theta)
                out.sips.append(ReplayedSip(t, len(out.sips) + 1, sip, odometry, pending))
                pending = None
    except (CodecError, InputError) as exc:
        raise InputError(f"{capture.path}: cannot replay: {exc}") from None
    return out
