"""Odometry: SIP counters to SI units in the world frame, as measured (estimating beyond that is
the application's business, so the driver needs neither filterpy nor scipy).

`OdometryTracker` must see every SIP in order: it unwraps the 15-bit counters the way ARIA does,
so a skipped SIP is harmless only while the robot moved less than the wrap window in between.
The firmware integrates XPOS/YPOS in its own odometric frame; the robot's start frame is that
frame moved to the first SIP's pose, and the world frame places the start pose where configured.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.geometry import wrap_angle
from drivers.params import RobotParams
from drivers.sip import StandardSip, heading_delta, position_delta


@dataclass(frozen=True)
class Odometry:
    """A robot's odometric state in the world frame: metres, radians, m/s, rad/s."""

    x: float
    y: float
    theta: float
    v: float
    omega: float


class OdometryTracker:
    """Integrates SIP position counters into a world-frame pose."""

    def __init__(self, params: RobotParams, start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.params = params
        self.start_pose = tuple(float(s) for s in start_pose)
        self._last: tuple[int, int, int] | None = None
        self._fw = [0.0, 0.0]  # firmware-frame displacement since the first SIP, mm
        self._dth = 0  # heading change since the first SIP, firmware units
        self._th0 = 0.0

    def update(self, sip: StandardSip) -> Odometry:
        p = self.params
        raw = (sip.xpos & 0x7FFF, sip.ypos & 0x7FFF, sip.thpos)
        if self._last is None:
            self._th0 = sip.thpos * p.angle_conv_rad
        else:
            self._fw[0] += position_delta(raw[0], self._last[0]) * p.dist_conv_mm
            self._fw[1] += position_delta(raw[1], self._last[1]) * p.dist_conv_mm
            self._dth += heading_delta(raw[2], self._last[2])
        self._last = raw
        sx, sy, sth = self.start_pose
        rot = sth - self._th0  # firmware frame -> world frame
        c, s = math.cos(rot), math.sin(rot)
        dx, dy = self._fw[0] / 1000.0, self._fw[1] / 1000.0
        v = (sip.lvel + sip.rvel) / 2.0 * p.vel_conv_mm_s / 1000.0
        if sip.rotvel_x10 is not None:
            omega = math.radians(sip.rotvel_x10 / 10.0)
        else:
            omega = p.omega_from_wheels(sip.lvel * p.vel_conv_mm_s, sip.rvel * p.vel_conv_mm_s)
        return Odometry(
            x=sx + c * dx - s * dy,
            y=sy + s * dx + c * dy,
            theta=wrap_angle(sth + self._dth * p.angle_conv_rad),
            v=v,
            omega=omega,
        )
