"""Plane geometry both ends of the wire share (the driver's odometry, the emulator's kinematics)."""

from __future__ import annotations

import math


def wrap_angle(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
