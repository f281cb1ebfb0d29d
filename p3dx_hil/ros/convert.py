"""What RosAria publishes, computed from a SIP with no ROS import: poses, covariances, bumpers, sonar.

Kept apart from the node so the default test suite, which has no rospy, checks every number the node
puts in a message. Frames and conventions are RosAria's (`RosAria.cpp`, `p3dx.p`); where RosAria errs
(all-zero covariances) the values are the project's filter's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.sip import StandardSip

# p3dx.p `SonarUnit`: (x mm, y mm, heading deg) of each disc on the robot (ARIA's parameter file)
P3DX_SONAR: tuple[tuple[float, float, float], ...] = (
    (69, 136, 90), (114, 119, 50), (148, 78, 30), (166, 27, 10),
    (166, -27, -10), (148, -78, -30), (114, -119, -50), (69, -136, -90),
    (-157, -136, -90), (-203, -119, -130), (-237, -78, -150), (-255, -27, -170),
    (-255, 27, 170), (-237, 78, 150), (-203, 119, 130), (-157, 136, 90),
)
P3DX_BUMPERS = (5, 5)  # p3dx.p NumFrontBumpers, NumRearBumpers
# the variance of what a planar robot's filter does not estimate (z, roll, pitch; lateral, vertical and
# tilt rates): large, so a fusing consumer (robot_localization) ignores it, as diff_drive_controller does
UNKNOWN_VARIANCE = 1e6
# the filter's state [x, y, theta, v, omega] in a ROS 6x6 covariance (x, y, z, rot x, rot y, rot z)
_POSE_AXES = (0, 1, 5)  # x, y, theta
_TWIST_AXES = (0, 5)  # linear x (v), angular z (omega)


def yaw_quaternion(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by `theta` about z (tf's createQuaternionFromYaw)."""
    half = theta / 2.0
    return 0.0, 0.0, math.sin(half), math.cos(half)


# a 6x6 ROS covariance with nothing known: the template each message's covariance starts from (a copy), so a
# message costs a list copy and a few stores, no numpy array (the node's pose is on a SIP's critical path)
_UNKNOWN_6X6: tuple[float, ...] = tuple(UNKNOWN_VARIANCE if i % 7 == 0 else 0.0 for i in range(36))
# (index into the filter's 5x5 row-major, index into the ROS 6x6 row-major) of each value copied across
_POSE_COPY = tuple((5 * i + j, 6 * a + b) for i, a in enumerate(_POSE_AXES) for j, b in enumerate(_POSE_AXES))
_TWIST_COPY = tuple((5 * (3 + i) + 3 + j, 6 * a + b) for i, a in enumerate(_TWIST_AXES) for j, b in enumerate(_TWIST_AXES))


def _embed(flat: Sequence[float], copy: tuple[tuple[int, int], ...]) -> list[float]:
    out = list(_UNKNOWN_6X6)
    for src, dst in copy:
        out[dst] = flat[src]
    return out


def covariances(p: np.ndarray) -> tuple[list[float], list[float]]:
    """(pose.covariance, twist.covariance) of `nav_msgs/Odometry`, 36 row-major values each, from the filter's
    5x5 `p` [x, y, theta, v, omega] in one conversion."""
    flat = p.ravel().tolist()
    return _embed(flat, _POSE_COPY), _embed(flat, _TWIST_COPY)


def pose_covariance(p: np.ndarray) -> list[float]:
    """The 36 row-major values of `nav_msgs/Odometry.pose.covariance` from the filter's 5x5 `p`."""
    return _embed(p.ravel().tolist(), _POSE_COPY)


def twist_covariance(p: np.ndarray) -> list[float]:
    """The 36 values of `twist.covariance`: v and omega from the filter's 5x5 `p`."""
    return _embed(p.ravel().tolist(), _TWIST_COPY)


def bumpers(stall_bumpers: int, front: int = P3DX_BUMPERS[0], rear: int = P3DX_BUMPERS[1]) -> tuple[list[bool], list[bool]]:
    """RosAria's reading of StallAndBumpers: front in the high byte (bit i+1 is bumper i, leftmost the
    LSB), rear in the low byte in reverse order (bumper i is bit `rear - i`); bit 0 of each is a stall."""
    high, low = (stall_bumpers >> 8) & 0xFF, stall_bumpers & 0xFF
    return ([bool(high & (1 << (i + 1))) for i in range(front)],
            [bool(low & (1 << (rear - i))) for i in range(rear)])


def charge_state(sip: StandardSip) -> int:
    """ARIA's charge state (0 not charging, 1 bulk, 2 overcharge, 3 float, 4 balance); -1 unknown: the SIP
    has no such byte."""
    return -1 if sip.charge_state is None else int(sip.charge_state)


@dataclass
class SonarRing:
    """The latest range of each disc: a SIP carries only the discs fired since the last one (ARIA keeps the
    others), so the ring is merged SIP by SIP; points are robot-local (base_link), metres, as RosAria's."""

    units: tuple[tuple[float, float, float], ...] = P3DX_SONAR
    range_conv_mm: float = 1.0

    def __post_init__(self) -> None:
        self.ranges: list[float | None] = [None] * len(self.units)

    def update(self, readings: Sequence[tuple[int, int]]) -> None:
        for disc, raw in readings:
            if 0 <= disc < len(self.units):
                self.ranges[disc] = raw * self.range_conv_mm

    def clear(self) -> None:
        """The sonar was switched off: old ranges are not what a new subscriber should see."""
        self.ranges = [None] * len(self.units)

    def points(self) -> list[tuple[float, float]]:
        """(x, y) in metres of each disc that has a reading: the disc's position plus its range along its
        heading (ARIA's ArSensorReading local coordinates). Discs never read are left out, as RosAria does."""
        out = []
        for (x, y, heading), r in zip(self.units, self.ranges, strict=True):
            if r is not None:
                th = math.radians(heading)
                out.append(((x + r * math.cos(th)) / 1000.0, (y + r * math.sin(th)) / 1000.0))
        return out


def port_url(port: str) -> str:
    """RosAria's `~port` as a link URL: `host:port` (RosAria's TCP form) becomes socket://host:port; a device
    path or a URL stays as it is."""
    if "://" in port or port.startswith("/"):
        return port
    host, sep, number = port.rpartition(":")
    if sep and host and number.isdigit():
        return f"socket://{host}:{number}"
    return port
