"""The formation's ROS topics from a run's ticks and events, with no ROS import: what `run --ros` publishes
(`p3dx_hil.ros.listener`) and what `export --bag/--rosbag2` writes (`p3dx_hil.ros.bag`), one definition.

A message is a topic and a nested dict of ROS 1 field names (time fields as `Stamp`, ns); each side
builds its own message objects from it (genpy's, rosbags'). The run's poses are world-frame, so each
robot's `<name>/odom` is the `world` frame (one identity transform on /tf_static) and its RosAria pose is
the filtered world pose. Every stamp is the tick's (or the event's) time: the run's start plus its t.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from p3dx_hil.core.snapshot import RobotSnapshot, TickSnapshot
from p3dx_hil.ros.convert import yaw_quaternion

WORLD = "world"
# rosgraph_msgs/Log levels, and which event kinds are warnings or errors (as run.mcap's foxglove.Log)
DEBUG, INFO, WARN, ERROR, FATAL = 1, 2, 4, 8, 16
EVENT_LEVELS = {"fault": ERROR, "error": ERROR, "stop": WARN, "stale": WARN, "safety": WARN}
EVENT_NODE = "/p3dx_hil"  # the Log's `name` (the node a run's events come from)


class Stamp(int):
    """A ROS time, in nanoseconds."""


@dataclass(frozen=True)
class Topic:
    name: str
    type: str  # ROS 1's pkg/Type
    latched: bool = False


@dataclass(frozen=True)
class Message:
    topic: Topic
    stamp: Stamp
    data: dict[str, Any]


def stamp_of(start_ns: int, t: float) -> Stamp:
    """The ROS time of run time `t` for a run that started at `start_ns`."""
    return Stamp(start_ns + round(t * 1e9))


def _header(stamp: Stamp, frame: str, seq: int = 0) -> dict[str, Any]:
    return {"seq": seq, "stamp": stamp, "frame_id": frame}


def _pose(x: float, y: float, theta: float) -> dict[str, Any]:
    qx, qy, qz, qw = yaw_quaternion(theta)
    return {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


class FormationTopics:
    """The topics of a run of `robots` (names, in the config's order) whose controlled point is
    `look_ahead` m ahead of the axle; keeps what publishes on change (motors_state)."""

    def __init__(self, robots: Sequence[str], look_ahead: float) -> None:
        self.robots, self.look_ahead = list(robots), look_ahead
        self.tf = Topic("/tf", "tf2_msgs/TFMessage")
        self.tf_static = Topic("/tf_static", "tf2_msgs/TFMessage", latched=True)
        self.reference = Topic("/formation/reference", "geometry_msgs/PointStamped")
        self.separation = Topic("/formation/separation", "std_msgs/Float64")
        self.separation_error = Topic("/formation/separation_error", "std_msgs/Float64")
        self.true_separation_error = Topic("/formation/true_separation_error", "std_msgs/Float64")
        self.rosout = Topic("/rosout", "rosgraph_msgs/Log")
        self.per_robot = {n: {
            "pose": Topic(f"/{n}/RosAria/pose", "nav_msgs/Odometry"),
            "battery_voltage": Topic(f"/{n}/RosAria/battery_voltage", "std_msgs/Float64"),
            "motors_state": Topic(f"/{n}/RosAria/motors_state", "std_msgs/Bool", latched=True),
            "command": Topic(f"/{n}/command", "geometry_msgs/TwistStamped"),
            "controlled_point": Topic(f"/{n}/controlled_point", "geometry_msgs/PointStamped"),
            "true_pose": Topic(f"/{n}/true_pose", "geometry_msgs/PoseStamped"),
        } for n in self.robots}
        self._motors: dict[str, bool] = {}

    def topics(self) -> list[Topic]:
        """Every topic, in a fixed order (what a bag's connections and a node's publishers are)."""
        run = [self.tf, self.tf_static, self.reference, self.separation, self.separation_error,
               self.true_separation_error, self.rosout]
        return run + [t for n in self.robots for t in self.per_robot[n].values()]

    def static(self, stamp: Stamp) -> Message:
        """/tf_static: `world` -> each robot's odom frame, the identity (the run's poses are world-frame)."""
        transforms = [{"header": _header(stamp, WORLD), "child_frame_id": f"{n}/odom",
                       "transform": {"translation": {"x": 0.0, "y": 0.0, "z": 0.0},
                                     "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}} for n in self.robots]
        return Message(self.tf_static, stamp, {"transforms": transforms})

    def tick(self, tick: TickSnapshot, stamp: Stamp) -> list[Message]:
        """One tick's messages: each robot's, then the formation's; what is not known (NaN) is left out."""
        out: list[Message] = []
        transforms = []
        for r in tick.robots:
            topics = self.per_robot[r.name]
            if _finite(r.x, r.y, r.theta):
                out.append(Message(topics["pose"], stamp, self._odometry(r, stamp, tick.step)))
                transforms.append({"header": _header(stamp, f"{r.name}/odom", tick.step),
                                   "child_frame_id": f"{r.name}/base_link",
                                   "transform": {"translation": {"x": r.x, "y": r.y, "z": 0.0},
                                                 "rotation": _pose(r.x, r.y, r.theta)["orientation"]}})
                point = {"x": r.x + self.look_ahead * math.cos(r.theta), "y": r.y + self.look_ahead * math.sin(r.theta),
                         "z": 0.0}
                out.append(Message(topics["controlled_point"], stamp, {"header": _header(stamp, WORLD, tick.step),
                                                                       "point": point}))
            if math.isfinite(r.battery_v):
                out.append(Message(topics["battery_voltage"], stamp, {"data": r.battery_v}))
            if self._motors.get(r.name) != r.motors_enabled:
                self._motors[r.name] = r.motors_enabled
                out.append(Message(topics["motors_state"], stamp, {"data": bool(r.motors_enabled)}))
            if _finite(r.v_cmd, r.omega_cmd):
                out.append(Message(topics["command"], stamp, {
                    "header": _header(stamp, f"{r.name}/base_link", tick.step),
                    "twist": {"linear": {"x": r.v_cmd, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": r.omega_cmd}}}))
            if _finite(r.true_x, r.true_y, r.true_theta):
                out.append(Message(topics["true_pose"], stamp, {"header": _header(stamp, WORLD, tick.step),
                                                                "pose": _pose(r.true_x, r.true_y, r.true_theta)}))
        if transforms:
            out.append(Message(self.tf, stamp, {"transforms": transforms}))
        ref_x, ref_y = tick.reference
        if _finite(ref_x, ref_y):
            out.append(Message(self.reference, stamp, {"header": _header(stamp, WORLD, tick.step),
                                                       "point": {"x": ref_x, "y": ref_y, "z": 0.0}}))
        for topic, value in ((self.separation, tick.separation), (self.separation_error, tick.separation_error),
                             (self.true_separation_error, tick.true_separation_error)):
            if math.isfinite(value):
                out.append(Message(topic, stamp, {"data": float(value)}))
        return out

    def _odometry(self, r: RobotSnapshot, stamp: Stamp, seq: int) -> dict[str, Any]:
        """RosAria's pose: the filtered pose and speeds (covariances zero, as RosAria's: a run records none)."""
        return {"header": _header(stamp, f"{r.name}/odom", seq), "child_frame_id": f"{r.name}/base_link",
                "pose": {"pose": _pose(r.x, r.y, r.theta), "covariance": [0.0] * 36},
                "twist": {"twist": {"linear": {"x": r.v if math.isfinite(r.v) else 0.0, "y": 0.0, "z": 0.0},
                                    "angular": {"x": 0.0, "y": 0.0, "z": r.omega if math.isfinite(r.omega) else 0.0}},
                          "covariance": [0.0] * 36}}

    def event(self, kind: str, text: str, stamp: Stamp) -> Message:
        """An event of the run as a /rosout line: `kind: text`, WARN or ERROR where run.mcap says so."""
        return Message(self.rosout, stamp, {"header": _header(stamp, ""), "level": EVENT_LEVELS.get(kind, INFO),
                                            "name": EVENT_NODE, "msg": f"{kind}: {text}", "file": "", "function": kind,
                                            "line": 0, "topics": []})
