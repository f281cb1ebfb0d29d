"""P3-DX conversion factors per subclass (ARIA `params/*.p`, MobileSim, p2os agree but where noted).

Protocol knowledge, like the codec: the driver reads SIPs with these factors and the emulator
writes them with the same ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.errors import InputError


@dataclass(frozen=True)
class RobotParams:
    """How firmware units map to SI for one robot subclass."""

    subclass: str
    dist_conv_mm: float  # mm per XPOS/YPOS unit
    angle_conv_rad: float = 2 * math.pi / 4096  # rad per THPOS unit (ARIA's code default; p3dx.p says 0.00153)
    vel_conv_mm_s: float = 1.0  # mm/s per L/R VEL unit
    diff_conv: float = 0.0056  # omega = (R - L) / 2 * diff_conv, R and L in mm/s: a 357 mm track
    range_conv_mm: float = 1.0
    vel2_divisor: int = 20  # VEL2 bytes in 20 mm/s units
    sip_cycle_s: float = 0.1
    watchdog_s: float = 2.0
    robot_radius_m: float = 0.25
    max_velocity_mm_s: int = 2200  # absolute limits of the .p files
    max_rot_velocity_deg_s: int = 500

    def omega_from_wheels(self, left_mm_s: float, right_mm_s: float) -> float:
        """Rotational velocity in rad/s from wheel speeds, as ARIA derives it without ROTVEL."""
        return (right_mm_s - left_mm_s) / 2.0 * self.diff_conv

    def wheels_from_unicycle(self, v_mm_s: float, omega_rad_s: float) -> tuple[float, float]:
        """Wheel speeds (left, right) in mm/s that make (v, omega) under this diff_conv."""
        half = omega_rad_s / self.diff_conv
        return v_mm_s - half, v_mm_s + half


P3DX = RobotParams("p3dx", dist_conv_mm=0.485)  # older H8 / uARCS controller
P3DX_SH = RobotParams("p3dx-sh", dist_conv_mm=1.0)  # SH controller

SUBCLASSES: dict[str, RobotParams] = {
    "p3dx": P3DX,
    "p3dx-sh": P3DX_SH,
    "p3dx-sh-lms1xx": RobotParams("p3dx-sh-lms1xx", dist_conv_mm=1.0),
    "p3dx-sh-lms500": RobotParams("p3dx-sh-lms500", dist_conv_mm=1.0),
}


def params_for(subclass: str) -> RobotParams:
    """Parameters for a SYNC2 subclass (ARIA lower-cases it); an unknown one is refused, as ARIA does."""
    key = subclass.strip().lower()
    if key not in SUBCLASSES:
        raise InputError(
            f"robot subclass {subclass!r} has no parameters; known: {', '.join(sorted(SUBCLASSES))}"
        )
    return SUBCLASSES[key]
