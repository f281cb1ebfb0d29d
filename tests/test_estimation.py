"""The application's EKF over the driver's odometry: it tracks, gates an impossible jump, wraps the heading."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.geometry import wrap_angle
from drivers.odometry import OdometryTracker
from drivers.params import P3DX_SH
from helpers import firmware_sip
from p3dx_hil.core.estimation import FilterNoise, OdometryFilter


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
