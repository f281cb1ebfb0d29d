"""Dead time: the command log, the prediction over the dead time, its online identification, and the
deployment that plans with it against unicycles that answer late."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.deployment import CentralisedPolicy, FormationController, point_reference, simulate_deployment
from controllers.evaluation import error_system
from controllers.latency import Accelerations, CommandLog, DeadTimeEstimator, predict_pose, unicycle_arc
from controllers.pretrained import load_pretrained
from controllers.reference import LineThenCircle


def test_the_log_gives_the_command_in_force_and_the_segments_over_a_span() -> None:
    log = CommandLog()
    for t, v in ((0.0, 0.1), (0.1, 0.2), (0.2, 0.3)):
        log.add(t, v, -v)
    assert log.in_force(-0.05, before=(9.0, 9.0)) == (9.0, 9.0)
    assert log.in_force(0.1) == (0.2, -0.2) and log.in_force(0.15) == (0.2, -0.2)
    segments = log.segments(0.05, 0.25)
    assert [round(h, 9) for h, _, _ in segments] == [0.05, 0.1, 0.05]
    assert [v for _, v, _ in segments] == [0.1, 0.2, 0.3]
    with pytest.raises(ValueError, match="time order"):
        log.add(0.1, 0.0, 0.0)


def test_the_log_forgets_what_is_older_than_its_window_but_the_command_then_in_force() -> None:
    log = CommandLog(seconds=1.0)
    for k in range(50):
        log.add(0.1 * k, 0.01 * k, 0.0)
    assert len(log) <= 12 and log.in_force(3.95) == pytest.approx((0.39, 0.0))


def test_prediction_over_the_dead_time_lands_where_a_late_robot_goes() -> None:
    """A unicycle acting on each command 0.25 s late: from where it is now, the commands still on their
    way say where it will be when the next one takes effect."""
    dead, dt = 0.25, 0.1
    rng = np.random.default_rng(3)
    log, applied = CommandLog(), []
    pose = (0.0, 0.0, 0.0)
    for k in range(40):
        t = k * dt
        log.add(t, float(rng.uniform(0.0, 0.3)), float(rng.uniform(-0.4, 0.4)))
        applied.append(t)
    # the truth: integrate on a fine grid, each command acting from its send time + dead
    fine, truth = 0.001, {}
    x, y, th = pose
    for j in range(int(round(4.5 / fine))):
        tau = j * fine
        v, w = log.in_force(tau - dead)
        x, y, th = unicycle_arc(x, y, th, v, w, fine)
        truth[round(tau + fine, 3)] = (x, y, th)
    now = 3.0
    seen = truth[round(now, 3)]
    predicted = predict_pose(seen, now, now + dead, log, dead)
    assert predicted == pytest.approx(truth[round(now + dead, 3)], abs=1e-3)  # the truth's 1 ms grid
    stale = truth[round(now, 3)]  # ignoring the dead time is off by centimetres
    assert math.dist(stale[:2], truth[round(now + dead, 3)][:2]) > 0.02


def _late_robot(dead: float, seconds: float = 30.0, seed: int = 0, sip_phase: int = 3):
    """A robot ramping at CONFIG accelerations toward each command `dead` s after it is sent; SIPs at a
    phase of the 100 ms tick, with a little noise. Returns its command log and the estimator fed its SIPs."""
    rng = np.random.default_rng(seed)
    acc = Accelerations()
    log, estimator = CommandLog(), DeadTimeEstimator(prior=0.15, accelerations=acc)
    velocity, command = np.zeros(2), (0.0, 0.0)
    for k in range(int(seconds * 10)):
        t = k * 0.1
        if k % 7 == 0:
            command = (float(rng.uniform(0.0, 0.3)), float(rng.uniform(-0.3, 0.3)))
        log.add(t, *command)
        for j in range(10):
            tau = t + 0.01 * j
            if j == sip_phase:  # the SIP reports the wheels as they are at tau
                estimator.add_measurement(tau, velocity[0] + rng.normal(0, 0.003), velocity[1] + rng.normal(0, 0.01))
            target = np.array(log.in_force(tau - dead + 1e-9))
            velocity = acc.ramp(velocity, target, 0.01)
    return log, estimator


@pytest.mark.parametrize("dead", [0.0, 0.1, 0.2, 0.3, 0.4])
def test_the_dead_time_is_identified_from_the_robots_answers(dead: float) -> None:
    log, estimator = _late_robot(dead)
    assert estimator.update(log) == pytest.approx(dead, abs=0.021)
    assert estimator.identified


def test_a_window_without_a_change_of_command_keeps_the_estimate() -> None:
    log, estimator = CommandLog(), DeadTimeEstimator(prior=0.12)
    for k in range(60):
        log.add(0.1 * k, 0.2, 0.0)
        estimator.add_measurement(0.1 * k + 0.03, 0.2, 0.0)
    assert estimator.update(log) == 0.12 and not estimator.identified


def test_the_point_reference_puts_the_axle_on_the_path_with_its_heading_along_it() -> None:
    ref = LineThenCircle()
    q0, p0, a0 = ref.at(40.0)  # on the 1 m circle
    lead, lead_velocity = point_reference(q0, p0, a0, 0.3)
    tangent = p0 / np.linalg.norm(p0)
    assert lead == pytest.approx(q0 + 0.3 * tangent)
    # the lead point's velocity is the derivative of q0 + l * tangent (finite difference)
    h = 1e-4
    later = point_reference(*ref.at(40.0 + h), 0.3)[0]
    assert lead_velocity == pytest.approx((later - lead) / h, abs=1e-5)
    at_rest = point_reference(q0, np.zeros(2), np.zeros(2), 0.3)
    assert at_rest[0] == pytest.approx(q0) and at_rest[1] == pytest.approx(np.zeros(2))


def _spacing(result, settle: int, scenario) -> tuple[float, float, float]:
    """RMS and max separation error over every pair (m), and the largest heading error from the
    reference's direction (deg), from step `settle` on."""
    poses, offsets, n = result.poses, scenario.formation.offset_array, scenario.size
    errors = np.stack([np.linalg.norm(poses[:, i, :2] - poses[:, j, :2], axis=1) - np.linalg.norm(offsets[i] - offsets[j])
                       for i in range(n) for j in range(i + 1, n)], axis=1)[settle:]
    _, p0, _ = scenario.reference().at(result.times)
    heading = (poses[:, :, 2] - np.arctan2(p0[:, 1], p0[:, 0])[:, None] + np.pi) % (2 * np.pi) - np.pi
    return float(np.sqrt(np.mean(errors**2))), float(np.abs(errors).max()), float(np.degrees(np.abs(heading[settle:]).max()))


TWO_STARTS = np.array([[0.0, 0.0, 0.0], [-1.0, -1.5, 0.0]])


@pytest.mark.parametrize("dead", [0.0, 0.3])
@pytest.mark.parametrize("policy", ["learned", "lqr"])
def test_two_robots_hold_the_1m_formation_on_robots_that_answer_late(dead: float, policy: str) -> None:
    actor = load_pretrained("two_robot_1m")
    sc = actor.scenario
    gain = actor.policy() if policy == "learned" else CentralisedPolicy(error_system(sc, "formation").lqr(0.1)[0])
    controller = FormationController(sc.formation, sc.reference(), gain, 0.3)
    result = simulate_deployment(controller, TWO_STARTS, dead_time=dead, accelerations=Accelerations(), planned=dead)
    rms, worst, heading = _spacing(result, 200, sc)
    assert rms <= 0.015 and worst <= 0.03 and heading <= 10.0


def test_closing_the_loop_on_the_measured_velocity_weaves_on_a_late_robot() -> None:  # the test above can fail
    actor = load_pretrained("two_robot_1m")
    sc = actor.scenario
    controller = FormationController(sc.formation, sc.reference(), actor.policy(), 0.3)
    result = simulate_deployment(controller, TWO_STARTS, dead_time=0.3, accelerations=Accelerations(), planned=None)
    _rms, worst, heading = _spacing(result, 200, sc)
    assert worst > 0.1 and heading > 30.0


@pytest.mark.parametrize("decel", [(0.3, math.radians(100)), (0.5, math.radians(150))])
def test_the_identifications_servo_model_is_ramp_step_by_step(decel: tuple[float, float]) -> None:
    """The estimator's servo (in its own buffers, the direction left unasked where the servo speeds up as fast
    as it slows down) gives `ramp`'s numbers, one grid step at a time, bit for bit."""
    from controllers.latency import STEP, _servo, ramp

    rng = np.random.default_rng(5)
    targets = np.round(rng.normal(0, 0.3, (26, 200, 2)), 2)
    targets[:, :7] = 0.0
    accel, slow = np.array([0.3, math.radians(100)]), np.array(decel)
    current = np.tile(np.array([0.05, -0.1]), (26, 1))
    model = _servo(targets, current[0], accel * STEP, slow * STEP)
    assert np.array_equal(model[:, 0], current)
    for g in range(targets.shape[1]):
        current = ramp(current, targets[:, g], accel, slow, STEP)
        assert np.array_equal(model[:, g + 1], current)
