"""Odometry: SIP units to the world frame across counter wraps."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.errors import InputError
from drivers.geometry import wrap_angle
from drivers.odometry import OdometryTracker
from drivers.params import P3DX, P3DX_SH, params_for
from drivers.sip import StandardSip
from helpers import ANGLE, firmware_sip


@pytest.mark.parametrize("params", [P3DX, P3DX_SH], ids=lambda p: p.subclass)
def test_world_frame_from_start_pose_across_wraps(params):
    """A robot circling far from the firmware origin ends where the world-frame geometry says."""
    start = (2.0, -1.0, math.radians(30))
    tracker = OdometryTracker(params, start)
    fw0 = (15000.0, 15500.0, math.radians(-100))  # near the 15.9 m wrap of the p3dx counters
    radius, w = 1500.0, 0.2
    odo = None
    for k in range(0, 400):
        t = k * 0.1
        th = fw0[2] + w * t
        x = fw0[0] + radius * (math.sin(th) - math.sin(fw0[2]))
        y = fw0[1] - radius * (math.cos(th) - math.cos(fw0[2]))
        odo = tracker.update(firmware_sip(x, y, th, params))
    # expected: the same arc drawn from the start pose in the world
    th_w = start[2] + w * 39.9
    ex = start[0] + radius / 1000 * (math.sin(th_w) - math.sin(start[2]))
    ey = start[1] - radius / 1000 * (math.cos(th_w) - math.cos(start[2]))
    assert odo.x == pytest.approx(ex, abs=2 * params.dist_conv_mm / 1000 + 2e-3)
    assert odo.y == pytest.approx(ey, abs=2 * params.dist_conv_mm / 1000 + 2e-3)
    assert abs(wrap_angle(odo.theta - th_w)) < 2 * ANGLE


def test_velocities_from_wheels_and_rotvel():
    tracker = OdometryTracker(P3DX)
    odo = tracker.update(StandardSip(lvel=150, rvel=250))
    assert odo.v == pytest.approx(0.2)
    assert odo.omega == pytest.approx((250 - 150) / 2 * 0.0056)  # DiffConv without ROTVEL
    odo = tracker.update(StandardSip(lvel=150, rvel=250, rotvel_x10=160))
    assert odo.omega == pytest.approx(math.radians(16.0))


def test_unknown_subclass_is_refused():
    assert params_for("P3DX-SH") is P3DX_SH
    with pytest.raises(InputError, match="'box'"):
        params_for("box")


@given(st.lists(st.integers(-4000, 4000), min_size=1, max_size=60), st.integers(0, 32767))
def test_unwrap_sums_any_step_sequence(steps, origin):
    tracker = OdometryTracker(P3DX_SH)
    raw = origin
    tracker.update(StandardSip(xpos=raw))
    for step in steps:
        raw = (raw + step) % 32768
        odo = tracker.update(StandardSip(xpos=raw))
    assert odo.x == pytest.approx(sum(steps) / 1000.0)
