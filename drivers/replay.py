"""Replay a wire capture without a robot: its robot-to-host bytes through the driver's codec and its
one decoder (`drivers.decoder`), as the live link decodes them.

This is the regression path from hardware: a session recorded on a robot (or AMRISim) becomes a test
that the driver still decodes what it decoded then. A new session after a SYNC2 continues from the
last pose, as a reconnect does, or starts where the host placed a simulator while connecting (its
SIM_SET_POSE before ENABLE, to the wire's 1 mm and 1 degree), as the driver anchors it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from drivers.capture import H2R, R2H, Capture
from drivers.decoder import Sample, SipDecoder, Truth
from drivers.errors import InputError
from drivers.params import params_for
from drivers.sip import (
    SIP_TYPES,
    CodecError,
    Command,
    ConfigPacket,
    Identity,
    Packet,
    PacketReader,
    PacketType,
    ReaderStats,
    decode_identity,
    decode_sim_set_pose,
)

Pose = tuple[float, float, float]


@dataclass
class Replay:
    identity: Identity | None = None
    config: ConfigPacket | None = None
    sips: list[Sample] = field(default_factory=list)  # every good SIP, `received_at` its capture time
    truths: dict[int, Truth] = field(default_factory=dict)  # a simulator's true pose, by the SIP's seq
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
    decoder = SipDecoder(str(capture.path))
    placements = iter(_placements(capture))
    try:
        for t, packet in packets:
            if packet.id == PacketType.SYNC2:
                out.identity, out.sessions = decode_identity(packet), out.sessions + 1
                pose = decoder.latest.pose if decoder.latest is not None else start_pose
                decoder.start(params_for(subclass or out.identity.subclass), next(placements, None) or pose)
                continue
            if packet.id in SIP_TYPES and not decoder.started:
                if handshake:
                    continue  # a stale session's SIPs, before our SYNC2
                decoder.start(params_for(subclass or "p3dx"), start_pose)
            sample = decoder.feed(packet, t)
            if sample is not None:
                out.sips.append(sample)
                if decoder.truth is not None and decoder.truth.seq == sample.seq:
                    out.truths[sample.seq] = decoder.truth
    except (CodecError, InputError) as exc:
        raise InputError(f"{capture.path}: cannot replay: {exc}") from None
    out.config = decoder.config
    return out


def _placements(capture: Capture) -> list[Pose | None]:
    """For each session (a SYNC2 reply, in order), where the host placed a simulator while connecting: the
    pose of its SIM_SET_POSE between that reply and its first ENABLE, as the wire carried it; else None."""
    readers = {R2H: PacketReader(), H2R: PacketReader()}
    out: list[Pose | None] = []
    connecting = False
    for chunk in capture.chunks:
        for packet in readers[chunk.direction].feed(chunk.data):
            if chunk.direction == R2H:
                if packet.id == PacketType.SYNC2:
                    out.append(None)
                    connecting = True
            elif connecting and packet.id == Command.ENABLE:
                connecting = False
            elif connecting and packet.id == Command.SIM_SET_POSE and out[-1] is None:
                out[-1] = _pose_set(packet)
    return out


def _pose_set(packet: Packet) -> Pose | None:
    try:
        return decode_sim_set_pose(packet.data).to_si()
    except CodecError:
        return None  # too short to be one: the simulator ignores it
