"""One robot's receive side: its packets, in order, to samples (odometry) and a simulator's true pose.

The one decoder of what a robot sends while it runs: the live link (`P3dx`) and a wire capture
(`drivers.replay`) both feed it, so a replay decodes exactly what the run decoded. A session
(`start`) anchors the odometry at a pose; the SIP count, the sequence numbers and the rate run on
across sessions, as they do across a reconnect.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from drivers.health import RateMeter
from drivers.odometry import Odometry, OdometryTracker
from drivers.params import RobotParams
from drivers.sip import (
    SIP_TYPES,
    CodecError,
    ConfigPacket,
    Packet,
    PacketType,
    StandardSip,
    decode_config,
    decode_simstat,
    decode_sip,
)

log = logging.getLogger(__name__)

Pose = tuple[float, float, float]


@dataclass(frozen=True)
class Sample:
    """The latest good SIP, when it arrived (clock seconds), its sequence number and the odometry."""

    sip: StandardSip
    received_at: float
    seq: int
    odometry: Odometry

    @property
    def pose(self) -> Pose:
        return (self.odometry.x, self.odometry.y, self.odometry.theta)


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


class SipDecoder:
    """SIPs to `Sample`s through one `OdometryTracker` a session, a SIMSTAT to the `Truth` of the SIP
    after it, CONFIG to `config`; counts SIPs and measures their rate."""

    def __init__(self, name: str = "") -> None:
        self.name = name  # for the log: the link's URL
        self.latest: Sample | None = None
        self.truth: Truth | None = None
        self.config: ConfigPacket | None = None
        self.sips = 0
        self.rate = RateMeter()
        self._odometry: OdometryTracker | None = None
        self._pending_truth: Pose | None = None
        # after SIM_SET_POSE: the pose placed, until a SIMSTAT confirms the simulator has moved the robot there (one
        # sent before it took the move still shows the old pose, metres away): no truth from SIMSTATs until then
        self.placed: Pose | None = None

    @property
    def started(self) -> bool:
        return self._odometry is not None

    def start(self, params: RobotParams, pose: Pose, config: ConfigPacket | None = None) -> None:
        """A new session: odometry from `pose` at its first SIP (a reconnect passes the last pose)."""
        self._odometry = OdometryTracker(params, pose)
        self._pending_truth = None
        self.config = config or self.config

    def feed(self, packet: Packet, now: float) -> Sample | None:
        """Handle one packet read at `now`; the new sample if it was a good SIP. An undecodable SIP or
        SIMSTAT is skipped (logged); a SIP before `start` is a usage error."""
        if packet.id in SIP_TYPES:
            try:
                sip = decode_sip(packet)
            except CodecError as exc:
                log.debug("%s: undecodable SIP: %s", self.name, exc)
                return None
            if self._odometry is None:
                raise RuntimeError(f"{self.name}: a SIP before the session started")
            odometry = self._odometry.update(sip)
            self.sips += 1
            self.latest = Sample(sip, now, self.sips, odometry)
            if self._pending_truth is not None:
                self.truth = Truth(*self._pending_truth, now, self.sips, odometry)
                self._pending_truth = None
            self.rate.add(now)
            return self.latest
        if packet.id == PacketType.CONFIG:
            self.config = decode_config(packet)
        elif packet.id == PacketType.SIMSTAT:
            try:
                pose = decode_simstat(packet).pose.to_si()
            except CodecError as exc:
                log.debug("%s: undecodable SIMSTAT: %s", self.name, exc)
                return None
            if self.placed is not None:
                if not _near(pose, self.placed):
                    return None  # the pose before the move
                self.placed = None
            self._pending_truth = pose  # the next SIP's instant
        return None


PLACED_WITHIN = (0.05, math.radians(3))  # m, rad: a SIMSTAT this near the pose placed shows the move done


def _near(pose: Pose, placed: Pose) -> bool:
    heading = math.remainder(pose[2] - placed[2], 2 * math.pi)
    return math.dist(pose[:2], placed[:2]) <= PLACED_WITHIN[0] and abs(heading) <= PLACED_WITHIN[1]
