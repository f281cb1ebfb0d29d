"""Kinematics under the firmware: velocities, limits, heading, watchdog, E_STOP, noise (SimClock time)."""

from __future__ import annotations

import math
from itertools import pairwise

import pytest

from drivers.sip import Command, decode_sip, position_delta
from mock_robot import RobotSettings
from wire import sim_robot, vel2_argument


def connected(**settings):
    r = sim_robot(RobotSettings(**settings))
    r.connect()
    return r


def test_vel_drives_straight_with_the_accel_ramp():
    r = connected()
    r.command(Command.VEL, 300)  # accel 300 mm/s^2: 1 s ramp (0.15 m), then 300 mm/s
    r.run(3.0, pulse=True)
    x, y, th = r.firmware.true_pose
    assert x == pytest.approx(0.15 + 0.6, abs=0.005) and y == pytest.approx(0) and th == pytest.approx(0)


def test_rvel_turns_in_place():
    r = connected()
    r.command(Command.RVEL, 30)  # rot accel 100 deg/s^2: 0.3 s ramp
    r.run(3.0, pulse=True)
    x, y, th = r.firmware.true_pose
    assert math.degrees(th) == pytest.approx(30 * 3.0 - 30 * 0.3 / 2, abs=0.5)
    assert abs(x) < 1e-9 and abs(y) < 1e-9


def test_vel_and_rvel_make_an_arc_matching_odometry_without_noise():
    r = connected()
    r.command(Command.VEL, 200)
    r.command(Command.RVEL, 20)
    r.run(5.0, pulse=True)
    x, y, th = r.firmware.true_pose
    ox, oy, oth = r.firmware.odometry
    assert y > 0.1 and (ox / 1000, oy / 1000, oth) == pytest.approx((x, y, th))


def test_vel2_independent_wheels_and_vel_switches_back():
    r = connected()
    r.command(Command.VEL2, vel2_argument(-200, 200))  # spin in place
    r.run(2.0, pulse=True)
    v, w = r.firmware.velocity
    assert v == pytest.approx(0) and w == pytest.approx(400 / 2 * 0.0056)  # omega = (R - L) / 2 * DiffConv
    sip = decode_sip(r.sent.take()[-1])
    assert sip.lvel < 0 < sip.rvel and sip.rotvel_x10 > 0
    r.command(Command.VEL, 200)  # back to VEL/RVEL: rotation stops
    r.run(3.0, pulse=True)
    v, w = r.firmware.velocity
    assert v == pytest.approx(200) and w == pytest.approx(0)


def test_vel2_forward_matches_the_wheels():
    r = connected()
    r.command(Command.VEL2, vel2_argument(200, 100))
    r.run(2.0, pulse=True)
    sip = decode_sip(r.sent.take()[-1])
    assert (sip.lvel, sip.rvel) == (200, 100)


def test_setv_and_setrv_limits_and_tops():
    r = connected()
    r.command(Command.SETV, 400)
    r.command(Command.VEL, 1000)
    r.command(Command.SETRV, 10)
    r.command(Command.RVEL, -90)
    r.run(3.0, pulse=True)
    v, w = r.firmware.velocity
    assert v == pytest.approx(400) and math.degrees(w) == pytest.approx(-10)
    r.command(Command.SETV, 9999)  # capped at TransVelTop 2200
    assert r.firmware.limits.trans_vel_max == 2200


def test_seta_sets_accel_and_decel_separately():
    r = connected()
    r.command(Command.SETA, 1000)
    r.command(Command.SETA, -100)
    r.command(Command.VEL, 500)
    r.run(0.5, pulse=True)
    assert r.firmware.velocity[0] == pytest.approx(500)
    r.command(Command.VEL, 0)
    r.run(1.0, pulse=True)
    assert r.firmware.velocity[0] == pytest.approx(400)


def test_head_and_dhead_stop_on_the_heading():
    r = connected()
    r.command(Command.HEAD, 90)
    r.run(4.0, pulse=True)
    assert math.degrees(r.firmware.odometry[2]) == pytest.approx(90, abs=0.5)
    assert r.firmware.velocity[1] == pytest.approx(0, abs=1e-3)
    r.command(Command.DHEAD, -45)
    r.run(4.0, pulse=True)
    assert math.degrees(r.firmware.odometry[2]) == pytest.approx(45, abs=0.5)
    assert decode_sip(r.sent.take()[-1]).control == 512


def test_move_travels_the_distance_and_stops_on_it():
    r = connected()
    r.command(Command.SETV, 200)
    r.command(Command.MOVE, 500)  # accelerate, cruise at SETV, brake at TransDecel to stop on the spot
    r.run(2.0, pulse=True)
    assert r.firmware.velocity[0] == pytest.approx(200, abs=1e-6)  # cruising at SETV, not beyond
    r.run(4.0, pulse=True)
    x, y, _ = r.firmware.odometry
    assert x == pytest.approx(500, abs=2) and y == pytest.approx(0, abs=1e-6) and r.firmware.velocity == (0.0, 0.0)
    r.command(Command.MOVE, -300)  # backwards
    r.run(5.0, pulse=True)
    assert r.firmware.odometry[0] == pytest.approx(200, abs=2) and not decode_sip(r.sent.take()[-1]).moving
    r.command(Command.MOVE, 1000)
    r.run(0.5, pulse=True)
    r.command(Command.VEL, 0)  # a VEL replaces the MOVE
    r.run(3.0, pulse=True)
    assert r.firmware.velocity[0] == 0.0 and r.firmware.odometry[0] < 300


def test_dchead_adjusts_the_heading_setpoint_not_the_heading():
    r = connected()
    r.command(Command.HEAD, 90)
    r.command(Command.DCHEAD, 45)  # at once: relative to the 90 asked for, not to where it points now
    r.run(5.0, pulse=True)
    assert math.degrees(r.firmware.odometry[2]) == pytest.approx(135, abs=0.5)
    r.command(Command.RVEL, 0)
    r.command(Command.DCHEAD, -45)  # no setpoint any more: relative to the current heading
    r.run(5.0, pulse=True)
    assert math.degrees(r.firmware.odometry[2]) == pytest.approx(90, abs=0.5)


def test_motion_needs_enable():
    r = sim_robot()
    r.connect(enable=False)
    r.command(Command.VEL, 300)
    r.run(1.0, pulse=True)
    assert r.firmware.true_pose[0] == 0 and r.firmware.counters.ignored_motion == 1
    r.command(Command.ENABLE, 1)
    r.command(Command.VEL, 300)
    r.run(1.0, pulse=True)
    assert r.firmware.true_pose[0] > 0
    r.command(Command.ENABLE, 0)  # clears the setpoint: the robot ramps down and stays down
    r.run(2.0, pulse=True)
    r.command(Command.ENABLE, 1)
    r.run(1.0, pulse=True)
    assert r.firmware.velocity == (0.0, 0.0)


def test_stop_and_estop():
    r = connected()
    r.command(Command.VEL, 1000)
    r.run(4.0, pulse=True)
    r.command(Command.E_STOP)  # max decel 1000 mm/s^2: stops within 1 s
    r.command(Command.VEL, 500)  # ignored while the E_STOP is in progress
    r.run(0.5, pulse=True)
    assert 0 < r.firmware.velocity[0] < 1000 and r.firmware.estop
    r.run(0.6, pulse=True)
    assert r.firmware.velocity[0] == 0 and not r.firmware.estop
    r.command(Command.VEL, 300)  # cleared once at rest
    r.run(2.0, pulse=True)
    r.command(Command.STOP)
    r.run(2.0, pulse=True)
    assert r.firmware.velocity == (0.0, 0.0) and r.firmware.counters.ignored_motion == 1


def test_watchdog_halts_within_2s_and_motion_resumes():
    r = connected()
    r.command(Command.VEL, 300)
    r.run(2.0, pulse=True)
    t_silent = r.clock.now() - 0.1  # the last PULSE went out one step before the end of run()
    r.run(1.8)
    assert r.firmware.counters.watchdog_trips == 0
    r.run(0.2)
    assert r.firmware.counters.watchdog_trips == 1
    r.run(1.5)  # decel 300 mm/s^2: at rest 1 s after the trip
    assert r.firmware.velocity[0] == 0 and r.clock.now() - t_silent < 4.0
    r.command(Command.PULSE)  # feeds the watchdog, does not release it
    r.run(0.5, pulse=True)
    assert r.firmware.velocity[0] == 0
    r.command(Command.VEL, 300)  # the host is back: the last command resumes
    r.run(2.0, pulse=True)
    assert r.firmware.velocity[0] == pytest.approx(300)


def test_watchdog_resumes_the_last_command_p2os_style():
    r = connected()
    r.command(Command.VEL, 300)
    r.run(2.5)  # p2os re-sends an unchanged VEL only after > 2 s: the robot stalls and restarts
    r.command(Command.RVEL, 0)
    r.run(1.5, pulse=True)
    assert r.firmware.counters.watchdog_trips == 1 and r.firmware.velocity[0] == pytest.approx(300)


def test_seto_resets_odometry_not_the_true_pose():
    r = connected()
    r.command(Command.VEL, 300)
    r.run(2.0, pulse=True)
    r.command(Command.VEL, 0)
    r.run(2.0, pulse=True)
    r.command(Command.SETO)
    r.run(0.1)
    sip = decode_sip(r.sent.take()[-1])
    assert (sip.xpos, sip.ypos, sip.thpos) == (0, 0, 0) and r.firmware.true_pose[0] > 0.4


def test_positions_wrap_at_15_bits():
    r = connected(subclass="p3dx")  # DistConv 0.485: wraps every 15.9 m
    r.command(Command.SETV, 2000)
    r.command(Command.SETA, 1000)
    r.command(Command.SETA, -1000)  # at rest 2 s after VEL 0
    r.command(Command.VEL, 2000)
    sips = []
    for i in range(150):
        if i == 120:
            r.command(Command.VEL, 0)  # come to rest so the last SIP holds the final pose
        r.run(0.1, pulse=True)
        sips += [decode_sip(p) for p in r.sent.take()]
    xs = [s.xpos for s in sips]
    assert max(xs) < 32768 and any(b < a for a, b in pairwise(xs))
    travelled = sum(position_delta(b, a) for a, b in pairwise(xs)) * 0.485 / 1000
    assert travelled == pytest.approx(r.firmware.true_pose[0] - xs[0] * 0.485 / 1000, abs=0.01)


def test_theta_in_range():
    r = connected()
    r.command(Command.RVEL, 100)
    seen = []
    for _ in range(60):
        r.run(0.1, pulse=True)
        seen += [decode_sip(p).thpos for p in r.sent.take()]
    assert min(seen) >= -2048 and max(seen) <= 2047 and min(seen) < -1900 and max(seen) > 1900


def _noisy_run(seed):
    r = connected(encoder_noise=0.02, slip=0.02, seed=seed)
    r.command(Command.VEL, 300)
    r.command(Command.RVEL, 10)
    r.run(5.0, pulse=True)
    return r.firmware.true_pose, r.firmware.odometry


def test_noise_makes_odometry_diverge_deterministically():
    (true_a, odo_a), (true_b, odo_b), (true_c, _) = _noisy_run(7), _noisy_run(7), _noisy_run(8)
    assert (true_a, odo_a) == (true_b, odo_b) and true_a != true_c
    assert abs(odo_a[0] / 1000 - true_a[0]) > 1e-5


def test_battery_drains():
    r = connected(battery_v=12.5, battery_drain_v_per_h=3600)  # 1 V/s, to see it in a short run
    r.run(0.5)
    first = decode_sip(r.sent.take()[0]).battery
    r.run(1.0)
    assert decode_sip(r.sent.take()[-1]).battery < first
