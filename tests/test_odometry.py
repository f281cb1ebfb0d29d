"""Odometry: SIP units to the world frame across counter wraps, and the filterpy EKF with its gate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.errors import InputError
from drivers.geometry import wrap_angle
from drivers.odometry import FilterNoise, OdometryFilter, OdometryTracker
from drivers.params import P3DX, P3DX_SH, params_for
from drivers.sip import StandardSip

ANGLE = 2 * math.pi / 4096


def firmware_sip(x_mm, y_mm, th_rad, params, lvel=0, rvel=0, rotvel=None):
    """What the firmware would send for a pose in its own frame (wrapping like the counters)."""
    return StandardSip(
        xpos=round(x_mm / params.dist_conv_mm) % 32768,
        ypos=round(y_mm / params.dist_conv_mm) % 32768,
        thpos=(round(th_rad / ANGLE) + 2048) % 4096 - 2048,
        lvel=lvel,
        rvel=rvel,
        rotvel_x10=rotvel,
    )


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


def test_filter_tracks_a_noisy_straight_line_and_estimates_speed():
    rng = np.random.default_rng(3)
    tracker = OdometryTracker(P3DX_SH)
    filt = OdometryFilter()
    for k in range(100):
        x = 300.0 * k * 0.1 + rng.normal(0, 3)
        state = filt.update(tracker.update(firmware_sip(x, 0, 0, P3DX_SH, 300 + rng.normal(0, 5), 300, 0)), k * 0.1)
    assert state.x == pytest.approx(2.97, abs=0.01)
    assert state.v == pytest.approx(0.3, abs=0.01)
    assert filt.rejected == 0
    assert state.covariance.shape == (5, 5) and np.all(np.linalg.eigvalsh(state.covariance) > 0)
    ahead = filt.predict(10.9)
    assert ahead.x == pytest.approx(state.x + 0.3, abs=0.01)


def test_gate_rejects_an_impossible_jump_then_recovers():
    tracker = OdometryTracker(P3DX_SH)
    filt = OdometryFilter(FilterNoise(max_rejections=3))
    for k in range(20):
        filt.update(tracker.update(firmware_sip(100.0 * k * 0.1, 0, 0, P3DX_SH, 100, 100, 0)), k * 0.1)
    before = filt.predict(2.0)
    jumped = filt.update(tracker.update(firmware_sip(3000.0, 0, 0, P3DX_SH, 100, 100, 0)), 2.0)
    assert not jumped.accepted and filt.rejected == 1
    assert jumped.x == pytest.approx(before.x, abs=1e-9)
    # the robot really is there now: after max_rejections in a row the filter restarts on odometry
    for k in range(2):
        last = filt.update(tracker.update(firmware_sip(3000.0 + 10 * (k + 1), 0, 0, P3DX_SH, 100, 100, 0)), 2.1 + 0.1 * k)
    assert filt.restarts == 1 and last.x == pytest.approx(3.02, abs=1e-6)


def test_heading_wraps_through_pi_without_a_jump():
    tracker = OdometryTracker(P3DX_SH)
    filt = OdometryFilter()
    for k in range(80):
        th = math.pi - 0.4 + 0.01 * k  # crosses +pi
        state = filt.update(tracker.update(firmware_sip(0, 0, th, P3DX_SH, 0, 0, round(math.degrees(0.1) * 10))), k * 0.1)
        assert -math.pi <= state.theta < math.pi
    assert filt.rejected == 0
    assert abs(wrap_angle(state.theta - 0.79)) < 0.01  # the start pose sets heading 0 at the first SIP
