"""The numbers the ROS node puts in its messages, checked without ROS: RosAria's bumper bits, ARIA's sonar
geometry, the filter's covariance in ROS's 6x6 layout, RosAria's parameters and their refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.errors import InputError
from drivers.sip import StandardSip
from p3dx_hil.ros import convert
from p3dx_hil.ros.params import NodeParams


def test_yaw_quaternion_is_a_unit_rotation_about_z():
    for theta in (0.0, 0.3, -2.0, math.pi):
        x, y, z, w = convert.yaw_quaternion(theta)
        assert (x, y) == (0.0, 0.0) and math.isclose(z * z + w * w, 1.0)
        assert math.isclose(2 * math.atan2(z, w), theta) or math.isclose(abs(theta), math.pi)


def test_covariances_put_the_filter_where_ros_reads_it():
    p = np.arange(25, dtype=float).reshape(5, 5)  # [x, y, theta, v, omega], distinct entries
    pose = np.array(convert.pose_covariance(p)).reshape(6, 6)
    assert pose[0, 0] == p[0, 0] and pose[1, 1] == p[1, 1] and pose[5, 5] == p[2, 2]
    assert pose[0, 1] == p[0, 1] and pose[0, 5] == p[0, 2] and pose[5, 1] == p[2, 1]
    assert pose[2, 2] == pose[3, 3] == pose[4, 4] == convert.UNKNOWN_VARIANCE  # z, roll, pitch: not estimated
    assert pose[2, 0] == 0.0
    twist = np.array(convert.twist_covariance(p)).reshape(6, 6)
    assert twist[0, 0] == p[3, 3] and twist[5, 5] == p[4, 4] and twist[0, 5] == p[3, 4] and twist[5, 0] == p[4, 3]
    assert twist[1, 1] == convert.UNKNOWN_VARIANCE
    both = convert.covariances(p)  # the node's one call per SIP: the same two lists, plain floats
    assert both == (convert.pose_covariance(p), convert.twist_covariance(p))
    assert all(type(v) is float for v in both[0] + both[1]) and len(both[0]) == len(both[1]) == 36


def test_bumpers_read_as_rosaria_reads_them():
    # front bumper 0 is bit 1 of the high byte; rear bumper 0 is bit 5 of the low byte (rear order reversed)
    front, rear = convert.bumpers((0b000010 << 8) | 0b100000)
    assert front == [True, False, False, False, False] and rear == [True, False, False, False, False]
    front, rear = convert.bumpers((0b100000 << 8) | 0b000010)
    assert front == [False, False, False, False, True] and rear == [False, False, False, False, True]
    assert convert.bumpers(0x0101) == ([False] * 5, [False] * 5)  # the wheel stall bits are not bumpers


def test_sonar_points_are_disc_position_plus_range_along_its_heading():
    ring = convert.SonarRing()
    assert ring.points() == []
    ring.update([(3, 1000)])  # disc 3: (166, 27) mm, heading 10 deg
    (x, y), = ring.points()
    assert math.isclose(x, (166 + 1000 * math.cos(math.radians(10))) / 1000)
    assert math.isclose(y, (27 + 1000 * math.sin(math.radians(10))) / 1000)
    ring.update([(0, 500), (99, 7)])  # a disc the robot does not have is ignored
    assert len(ring.points()) == 2  # disc 3 is kept from the SIP before: a SIP carries only fresh discs
    ring.clear()
    assert ring.points() == []


def test_charge_state_unknown_without_the_byte():
    assert convert.charge_state(StandardSip()) == -1
    assert convert.charge_state(StandardSip(charge_state=3)) == 3


@pytest.mark.parametrize(("port", "url"), [
    ("/dev/ttyUSB0", "/dev/ttyUSB0"), ("localhost:8101", "socket://localhost:8101"),
    ("10.0.0.5:7000", "socket://10.0.0.5:7000"), ("socket://h:1", "socket://h:1"), ("p3dxsim://r0", "p3dxsim://r0"),
])
def test_rosaria_port_becomes_a_link_url(port, url):
    assert convert.port_url(port) == url


def getter(values):
    return lambda name, default: values.get(name, default)


def test_params_default_to_rosarias():
    p = NodeParams.read(getter({}))
    assert (p.port, p.baud, p.odom_frame, p.base_link_frame, p.bumpers_frame, p.sonar_frame, p.cmd_vel_timeout) == (
        "/dev/ttyUSB0", 0, "odom", "base_link", "bumpers", "sonar", 0.6)
    assert (p.ticks_mm, p.drift_factor, p.rev_count) == (None, None, None)
    assert p.watchdog == 0.6


def test_params_rosarias_unset_values_mean_the_robots_own():
    p = NodeParams.read(getter({"TicksMM": -1, "DriftFactor": -99999, "RevCount": 0, "cmd_vel_timeout": 0}))
    assert (p.ticks_mm, p.drift_factor, p.rev_count) == (None, None, None)
    assert p.watchdog is None  # <= 0: off, as RosAria
    p = NodeParams.read(getter({"TicksMM": 128, "DriftFactor": 0, "RevCount": 32550, "cmd_vel_timeout": 2}))
    assert (p.ticks_mm, p.drift_factor, p.rev_count, p.watchdog) == (128, 0, 32550, 2.0)


@pytest.mark.parametrize(("name", "value"), [
    ("cmd_vel_timeout", "abc"), ("cmd_vel_timeout", float("nan")), ("cmd_vel_timeout", True), ("baud", 12345),
    ("baud", "9600"), ("TicksMM", 1.5), ("TicksMM", 70000), ("DriftFactor", 40000), ("RevCount", "x"),
    ("odom_frame", ""), ("port", 5),
])
def test_bad_params_are_one_line_naming_the_param(name, value):
    with pytest.raises(InputError) as err:
        NodeParams.read(getter({name: value}))
    assert f"~{name}" in str(err.value) and "\n" not in str(err.value)
