"""Replay a wire capture without a robot: its robot-to-host bytes through the driver's codec, odometry
and filter, as `P3dx` and the run loop use them.

This is the regression path from hardware: a session recorded on a robot (or AMRISim) becomes a test
that the driver still decodes what it decoded then. `replay_sips` mirrors `P3dx._handle` (SIPs in
order through one `OdometryTracker`, a SIMSTAT belonging to the SIP after it, a new session after a
SYNC2 continuing from the last pose as `reconnect` does); `replay_filter` mirrors the run loop's
`_read_all`/`predict` at the run's tick times when they are known.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

from drivers.capture import Capture
from drivers.errors import InputError
from drivers.odometry import FilteredState, FilterNoise, Odometry, OdometryFilter, OdometryTracker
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

TICK_SLACK_S = 1e-9  # a SIP read at a tick's own time belongs to that tick (float sums of dt differ by ~1e-15)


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


def replay_filter(sips: Sequence[ReplayedSip], noise: FilterNoise, ticks: Sequence[float] | None = None,
                  first_read: float | None = None) -> list[tuple[float, FilteredState]]:
    """The filtered state the run saw: at each of `ticks` (capture times), the latest new SIP, then a
    prediction to the tick, as `Experiment._read_all` and `_member` do. Before the first tick, the
    latest SIP at `first_read` (when the run's filters started) and every SIP after it. Without
    ticks: one update per SIP, at its time."""
    kf, out = OdometryFilter(noise), []
    if not ticks:
        for s in sips:
            out.append((s.t, kf.update(s.odometry, s.t)))
        return out
    i, fed = 0, -1
    start = ticks[0] if first_read is None else first_read
    while i < len(sips) and sips[i].t <= start + TICK_SLACK_S:
        i += 1
    if first_read is not None and i:
        fed = i - 1
        kf.update(sips[fed].odometry, sips[fed].t)
    for k, tick in enumerate(ticks):
        limit = tick + TICK_SLACK_S
        if k == 0 and first_read is not None:  # the wait for first SIPs: each SIP as it came
            while i < len(sips) and sips[i].t <= limit:
                kf.update(sips[i].odometry, sips[i].t)
                fed, i = i, i + 1
        while i < len(sips) and sips[i].t <= limit:
            i += 1
        if i - 1 > fed:
            fed = i - 1
            kf.update(sips[fed].odometry, sips[fed].t)
        if kf.started:
            out.append((tick, kf.predict(tick)))
    return out
