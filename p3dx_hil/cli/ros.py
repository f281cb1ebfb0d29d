"""`p3dx-hil ros [URL] [NAME:=VALUE ...]`: a ROS 1 node with RosAria's interface (p3dx_hil.ros.node).

The arguments after the URL are ROS's own, as for any node: remappings (`cmd_vel:=/teleop`), private
parameters (`_cmd_vel_timeout:=2.0`), `__name:=`, `__ns:=`, `__master:=`. Without a URL the robot is
`~port` (RosAria's: a device, or host:port for TCP). `p3dxsim://NAME` starts an emulated robot in this
process when none of that name is registered, so ROS code has a P3-DX with no hardware and no ARIA.
No master, a bad URL or a bad parameter is one line and exit 2; every way out stops the robot.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

NODE_NAME = "RosAria"  # RosAria's default: its users' launch files and remappings name it
SWITCH_INTERVAL_S = 0.0005
EMBEDDED_SONAR_MM = 2500  # what each disc of an embedded robot reads (a room's walls, 2.5 m away)
INSTALL = ("p3dx-hil ros needs ROS 1's rospy (Debian: apt-get install ros-base python3-rospy python3-nav-msgs "
           "python3-sensor-msgs python3-std-srvs python3-tf2-msgs python3-genpy), from /usr/bin/python3 or a venv "
           "made from it with --system-site-packages; see README 'ROS 1')")


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    parser.add_argument("args", nargs="*", metavar="[URL] [NAME:=VALUE ...]",
                        help="the robot (/dev/ttyUSB0, socket://HOST:PORT, p3dxsim://NAME; default: ~port), then "
                             "ROS remappings and _param:=value, as for any node")


def split_args(args: list[str]) -> tuple[str | None, list[str]]:
    """(the URL or None, the ROS arguments); more than one plain argument is a user's error."""
    from drivers.errors import InputError

    ros = [a for a in args if ":=" in a]
    plain = [a for a in args if ":=" not in a]
    if len(plain) > 1:
        raise InputError(f"one robot URL expected, got {len(plain)}: {' '.join(plain)} (ROS arguments are NAME:=VALUE)")
    return (plain[0] if plain else None), ros


def main(args: argparse.Namespace) -> int:
    from drivers.errors import LinkError

    url, ros_args = split_args(args.args)
    # rospy reads the namespace and the master (__ns:=, __master:=) from sys.argv when it is imported
    sys.argv = [sys.argv[0], *ros_args]
    try:
        import rosgraph
        import rospy
    except ImportError as exc:
        from p3dx_hil.config.file import MissingExtra

        raise MissingExtra(f"{INSTALL} ({exc})") from exc
    master = rosgraph.get_master_uri()
    if not rosgraph.is_master_online(master):
        raise LinkError(f"no ROS master at {master}: start roscore, or set ROS_MASTER_URI")
    rospy.init_node(NODE_NAME, argv=sys.argv, disable_signals=True)  # our signals: every way out stops the robot
    # the reader thread publishes each SIP itself (~0.5 ms of Python a SIP); with the default 5 ms GIL switch
    # interval rospy's cmd_vel thread, or a writer thread a full socket needs, could wait behind it for a whole
    # interval; 0.5 ms keeps such a wait short (measured before the reader published: pose p99 6.2 -> 5.6 ms)
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    reason: list[str] = []
    rospy.core.add_preshutdown_hook(reason.append)
    try:
        return _serve(url, reason)
    finally:
        rospy.signal_shutdown("p3dx-hil ros: done")


def _serve(url: str | None, reason: list[str]) -> int:
    import rospy

    from drivers.clock import WallClock
    from p3dx_hil.cli import signalled
    from p3dx_hil.core.signals import Terminated
    from p3dx_hil.ros import convert
    from p3dx_hil.ros.node import RosAriaNode, calibrate
    from p3dx_hil.ros.params import IGNORED, NodeParams

    params = NodeParams.read(lambda name, default: rospy.get_param("~" + name, default))
    for name in IGNORED:
        if rospy.has_param("~" + name):
            rospy.logwarn("~%s is ARIA's own: not used here", name)
    url = url or convert.port_url(params.port)
    clock = WallClock()
    embedded = _embedded(url, clock)
    try:
        robot = _connect(url, params, clock)
        node = None
        try:
            calibrate(robot, params)
            node = RosAriaNode(robot, params, clock=clock)
            rospy.loginfo("%s: robot %s on %s, publishing", rospy.get_name(), robot.identity.name, url)
            node.spin()
        except (KeyboardInterrupt, Terminated) as exc:
            _close(node, robot)
            return signalled("ros", exc, _stopped(robot))
        finally:
            _close(node, robot)
    finally:
        if embedded is not None:
            embedded()
    said = reason[0] if reason else "shut down"
    print(f"p3dx-hil ros: {said}; {_stopped(robot)}", file=sys.stderr)
    return 0


def _connect(url: str, params: Any, clock: Any) -> Any:
    from drivers.robot import P3dx

    timeout = params.watchdog
    robot = P3dx(url, clock=clock, baud=params.baud or 9600, sonar=False, place=False,
                 # the driver's own command watchdog is the backstop of the node's, never ahead of it
                 command_timeout=None if timeout is None else timeout + 0.5)
    robot.connect()
    return robot


def _close(node: Any, robot: Any) -> None:
    if node is not None:
        node.close()
    robot.close()  # idempotent: a node never built still closes its robot


def _stopped(robot: Any) -> str:
    return f"robot stopped ({robot.stop_report or 'stop sent'})"


def _embedded(url: str, clock: Any) -> Any:
    """For p3dxsim://NAME with no such robot yet: start one here; returns what takes it down (else None)."""
    if not url.startswith("p3dxsim://"):
        return None
    from mock_robot import inprocess
    from mock_robot.firmware import Firmware
    from mock_robot.settings import RobotSettings

    name = url.split("://", 1)[1]
    try:
        inprocess.lookup(name)
        return None
    except Exception:
        pass
    inprocess.register(name, Firmware(RobotSettings(name=name, sonar_range_mm=EMBEDDED_SONAR_MM), clock, log_limit=3000))
    return lambda: inprocess.unregister(name)
