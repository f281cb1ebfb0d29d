"""`p3dx-hil ros` against a real roscore and the real ROS tools, the emulator over real TCP (issue 29).

A roscore on a free port (its own process group, ended by the module); each node a real `p3dx-hil ros`
process; this test process is a rospy node too (subscribing, publishing, tf2's listener), and the
emulated robot's command log is the wire, where the stops are judged. Needs ROS 1 (Debian's rospy):
run in a venv made from /usr/bin/python3 --system-site-packages (`.ci/run` does), else skipped.
"""

from __future__ import annotations

import math
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

rospy = pytest.importorskip("rospy", reason="ROS 1's rospy is not importable here (the ros tests need Debian's "
                                            "ROS 1 and a venv from /usr/bin/python3 --system-site-packages)")
if shutil.which("roscore") is None:
    pytest.skip("no roscore on PATH (Debian: apt-get install ros-base)", allow_module_level=True)

from geometry_msgs.msg import Twist  # noqa: E402

from drivers.sip import Command  # noqa: E402
from helpers import wait_until  # noqa: E402
from mock_robot import Firmware, RobotSettings  # noqa: E402
from mock_robot.tcp import TcpRobotServer  # noqa: E402
from p3dx_hil.ros.messages import BUMPER_STATE_MD5  # noqa: E402
from ros_harness import Master, NodeProcess, end_group, free_port, group_alive, spawn  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(180)]

SONAR_MM = 2000
SIP_S = 0.1


@pytest.fixture(scope="module")
def master(tmp_path_factory):
    """One roscore for the module; this process joins it as a rospy node."""
    import os

    m = Master(tmp_path_factory.mktemp("roshome"))
    os.environ.update(ROS_MASTER_URI=m.uri, ROS_HOME=m.env["ROS_HOME"], ROS_IP="127.0.0.1")
    rospy.init_node("p3dx_hil_tests", argv=["test_ros"], anonymous=True, disable_signals=True)
    yield m
    rospy.signal_shutdown("tests done")
    m.stop()


@pytest.fixture
def robots():
    """`robots(name)`: an emulated P3-DX (sonar: every disc reads 2 m) served on a free TCP port."""
    servers: list[TcpRobotServer] = []

    def make(name: str = "ros") -> TcpRobotServer:
        servers.append(TcpRobotServer(Firmware(RobotSettings(name=name, sonar_range_mm=SONAR_MM))).start())
        return servers[-1]

    yield make
    for s in servers:
        s.stop()


@pytest.fixture
def nodes(master, tmp_path):
    """`nodes(url, *ros_args)`: a running `p3dx-hil ros` process, advertising; Ctrl-C'd after the test."""
    started: list[NodeProcess] = []

    def start(url: str, *args: str, ns: str = "") -> NodeProcess:
        forget_params(f"{ns}/RosAria")
        node = NodeProcess(master, [url, *args], tmp_path / f"node{len(started)}")
        started.append(node)
        node.wait_ready(master, f"{ns}/RosAria")
        return node

    yield start
    for node in started:
        if node.proc.poll() is None:
            node.interrupt()


def forget_params(node: str) -> None:
    """A node's private parameters outlive it on the master (`_x:=y` sets them there): each test starts clean."""
    if rospy.has_param(node):
        rospy.delete_param(node)


def tool(master, *argv: str, timeout: float = 20.0) -> subprocess.CompletedProcess:
    """One of ROS's own command-line tools against the test master."""
    return subprocess.run(list(argv), env=master.env, capture_output=True, text=True, timeout=timeout, check=False)


class Tap:
    """Everything one topic brings (any type, with its connection header), with the receipt times."""

    def __init__(self, topic: str) -> None:
        self.messages: list[rospy.AnyMsg] = []
        self.times: list[float] = []
        self._lock = threading.Lock()
        self.sub = rospy.Subscriber(topic, rospy.AnyMsg, self._got, tcp_nodelay=True)

    def _got(self, msg: rospy.AnyMsg) -> None:
        with self._lock:
            self.messages.append(msg)
            self.times.append(time.monotonic())

    def rate(self) -> float:
        with self._lock:
            return (len(self.times) - 1) / (self.times[-1] - self.times[0]) if len(self.times) > 1 else 0.0

    def header(self, key: str) -> str:
        wait_until(lambda: self.messages, 5.0, f"a message on {self.sub.name}")
        return self.messages[0]._connection_header[key]

    def decoded(self, cls):
        return [cls().deserialize(m._buff) for m in list(self.messages)]

    def close(self) -> None:
        self.sub.unregister()


def vel_commands(firmware: Firmware) -> list[tuple[float, int]]:
    """(receive time, mm/s) of every VEL the robot got."""
    return [(t, c.int_arg()) for t, c in firmware.commands(Command.VEL)]


# --- the topics --------------------------------------------------------------------------------

TOPICS = {  # RosAria's: type, latched
    "/RosAria/pose": ("nav_msgs/Odometry", False),
    "/tf": ("tf2_msgs/TFMessage", False),
    "/tf_static": ("tf2_msgs/TFMessage", True),
    "/RosAria/bumper_state": ("rosaria/BumperState", False),
    "/RosAria/battery_voltage": ("std_msgs/Float64", False),
    "/RosAria/battery_recharge_state": ("std_msgs/Int8", True),
    "/RosAria/motors_state": ("std_msgs/Bool", True),
}
PERIODIC = ("/RosAria/pose", "/tf", "/RosAria/bumper_state", "/RosAria/battery_voltage")


def test_topics_types_latching_and_rates(master, robots, nodes):
    server = robots()
    nodes(server.url)
    types = dict(rospy.get_published_topics())
    for topic, (kind, _) in TOPICS.items():
        assert types.get(topic) == kind, topic
    assert types["/RosAria/battery_state_of_charge"] == "std_msgs/Float32"  # advertised; a p3dx never publishes it
    assert types["/RosAria/sonar"] == "sensor_msgs/PointCloud"
    assert types["/RosAria/sonar_pointcloud2"] == "sensor_msgs/PointCloud2"
    out = tool(master, "rostopic", "info", "/RosAria/cmd_vel").stdout
    assert "geometry_msgs/Twist" in out and "/RosAria" in out.split("Subscribers:")[1]

    taps = {topic: Tap(topic) for topic in TOPICS}
    time.sleep(3.0)
    try:
        for topic, (_, latched) in TOPICS.items():
            assert taps[topic].header("latching") == ("1" if latched else "0"), topic
        for topic in PERIODIC:
            assert taps[topic].rate() >= 9.5, f"{topic}: {taps[topic].rate():.2f} Hz"
        for topic in ("/RosAria/motors_state", "/RosAria/battery_recharge_state", "/tf_static"):
            assert len(taps[topic].messages) == 1, topic  # latched, once: nothing changed
        from std_msgs.msg import Bool, Int8

        assert taps["/RosAria/motors_state"].decoded(Bool)[0].data is True  # enabled at start-up, as RosAria
        assert taps["/RosAria/battery_recharge_state"].decoded(Int8)[0].data == 0
    finally:
        for tap in taps.values():
            tap.close()
    hz = tool(master, "timeout", "-s", "INT", "4", "rostopic", "hz", "/RosAria/pose")  # the real tool agrees
    rates = [float(line.split()[-1]) for line in hz.stdout.splitlines() if line.startswith("average rate")]
    assert rates and rates[-1] >= 9.5, hz.stdout


def test_pose_and_bumper_state_contents(master, robots, nodes):
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Float64

    from p3dx_hil.ros.messages import bumper_state_class

    server = robots()
    nodes(server.url)
    pose, bumpers, volts = Tap("/RosAria/pose"), Tap("/RosAria/bumper_state"), Tap("/RosAria/battery_voltage")
    wait_until(lambda: len(pose.messages) >= 3 and bumpers.messages and volts.messages, 5.0, "messages")
    now = rospy.get_rostime().to_sec()
    odom = pose.decoded(Odometry)[-1]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert 0.0 <= now - odom.header.stamp.to_sec() < 1.0  # the SIP's arrival, on the host clock
    cov = odom.pose.covariance
    assert cov[0] > 0 and cov[7] > 0 and cov[35] > 0  # the filter's: RosAria's are all zero
    assert odom.twist.covariance[0] > 0 and odom.twist.covariance[35] > 0
    assert bumpers.header("md5sum") == BUMPER_STATE_MD5 and bumpers.header("type") == "rosaria/BumperState"
    state = bumpers.decoded(bumper_state_class())[-1]
    assert state.header.frame_id == "bumpers"
    assert list(state.front_bumpers) == [False] * 5 and list(state.rear_bumpers) == [False] * 5
    assert math.isclose(volts.decoded(Float64)[-1].data, server.firmware.battery_v, abs_tol=0.11)
    for tap in (pose, bumpers, volts):
        tap.close()


def test_sonar_only_while_subscribed(master, robots, nodes):
    from sensor_msgs.msg import PointCloud, PointCloud2

    server = robots()
    nodes(server.url)
    firmware = server.firmware
    time.sleep(0.5)
    assert not firmware.sonar_on  # off at start-up, as RosAria
    cloud = Tap("/RosAria/sonar")
    wait_until(lambda: firmware.sonar_on, 2.0, "sonar switched on by the first subscriber")
    wait_until(lambda: len(cloud.messages) >= 5, 3.0, "sonar clouds")
    last = cloud.decoded(PointCloud)[-1]
    assert last.header.frame_id == "sonar" and len(last.points) == 16
    p3 = last.points[3]  # disc 3 at (166, 27) mm, 10 deg: 2 m along it
    assert math.isclose(p3.x, (166 + SONAR_MM * math.cos(math.radians(10))) / 1000, abs_tol=1e-4)
    assert math.isclose(p3.y, (27 + SONAR_MM * math.sin(math.radians(10))) / 1000, abs_tol=1e-4)
    cloud2 = Tap("/RosAria/sonar_pointcloud2")
    cloud.close()
    wait_until(lambda: len(cloud2.messages) >= 3, 3.0, "sonar_pointcloud2")
    assert firmware.sonar_on  # one subscriber left: still on
    c2 = cloud2.decoded(PointCloud2)[-1]
    assert (c2.height, c2.width, c2.point_step, [f.name for f in c2.fields]) == (1, 16, 12, ["x", "y", "z"])
    cloud2.close()
    wait_until(lambda: not firmware.sonar_on, 2.0, "sonar switched off by the last subscriber leaving")


# --- commands ----------------------------------------------------------------------------------


def last_stream_command(vels: list[tuple[float, int]], before: float) -> float:
    """The time of the last VEL of a 10 Hz stream before `before` (the keep-alive re-sends come >= 0.4 s apart)."""
    stream = [t for (t, v), (t0, _) in zip(vels[1:], vels[:-1], strict=True) if v != 0 and t < before and t - t0 < 0.25]
    return stream[-1]


@pytest.mark.parametrize("timeout", [0.6, 2.0])
def test_rostopic_pub_drives_and_silence_stops_within_the_timeout(master, robots, nodes, timeout):
    from nav_msgs.msg import Odometry

    server = robots()
    nodes(server.url, f"_cmd_vel_timeout:={timeout}")
    firmware, pose = server.firmware, Tap("/RosAria/pose")
    pub = spawn(["rostopic", "pub", "-r", "10", "/RosAria/cmd_vel", "geometry_msgs/Twist",
                 "{linear: {x: 0.2}, angular: {z: 0.1}}"], env=master.env, stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL)
    try:
        wait_until(lambda: firmware.velocity[0] > 150, 5.0, "the robot driving at 0.2 m/s")
        time.sleep(1.0)
        odom = pose.decoded(Odometry)[-1]  # its SIPs show it
    finally:
        end_group(pub, signal.SIGINT)
    assert odom.pose.pose.position.x > 0.1 and math.isclose(odom.twist.twist.linear.x, 0.2, abs_tol=0.03)
    assert odom.twist.twist.angular.z > 0.05
    wait_until(lambda: vel_commands(firmware)[-1][1] == 0, timeout + 2.0, "VEL 0 on the wire")
    vels = vel_commands(firmware)
    zero_at = next(t for t, v in reversed(vels) if v == 0)
    silence = zero_at - last_stream_command(vels, zero_at)
    print(f"cmd_vel_timeout {timeout}: VEL 0 on the wire {silence:.4f} s after the last cmd_vel")
    assert timeout - 0.02 <= silence <= timeout + SIP_S, f"stopped {silence:.3f} s after the last cmd_vel"
    pose.close()


def test_nan_cmd_vel_is_dropped_and_the_robot_commanded_to_zero(master, robots, nodes):
    server = robots()
    node = nodes(server.url)
    firmware = server.firmware
    pub = rospy.Publisher("/RosAria/cmd_vel", Twist, queue_size=10)
    wait_until(lambda: pub.get_num_connections() > 0, 5.0, "the node subscribed")
    pub.publish(Twist())
    for _ in range(5):
        msg = Twist()
        msg.linear.x, msg.angular.z = 1.0, -3.0  # beyond the clamp
        pub.publish(msg)
        time.sleep(0.1)
    wait_until(lambda: vel_commands(firmware)[-1][1] == 400, 2.0, "the clamp's 400 mm/s on the wire")
    assert [c.int_arg() for _, c in firmware.commands(Command.RVEL)][-1] == -22  # floor(degrees(0.4))
    bad = Twist()
    bad.linear.x = float("nan")
    sent = time.monotonic()
    pub.publish(bad)
    wait_until(lambda: vel_commands(firmware)[-1][1] == 0, 1.0, "VEL 0 after a NaN cmd_vel")
    assert vel_commands(firmware)[-1][0] - sent < 0.1  # at once, not at the watchdog's timeout
    assert "not finite" in node.stderr + node.stdout
    pub.unregister()


def test_services_toggle_the_motors_as_the_sips_show(master, robots, nodes):
    server = robots()
    nodes(server.url)
    firmware = server.firmware
    wait_until(lambda: firmware.motors_enabled, 2.0, "motors enabled at start-up")
    result = tool(master, "rosservice", "call", "/RosAria/disable_motors")
    assert result.returncode == 0, result.stderr
    wait_until(lambda: not firmware.motors_enabled, 1.0, "motors disabled")
    out = tool(master, "rostopic", "echo", "-n", "1", "/RosAria/motors_state").stdout  # latched: at once
    assert "data: False" in out
    time.sleep(1.5)  # longer than the driver's give-up: held off, not ENABLEd again, no fault
    assert not firmware.motors_enabled
    assert tool(master, "rosservice", "call", "/RosAria/enable_motors").returncode == 0
    wait_until(lambda: firmware.motors_enabled, 1.0, "motors enabled")
    assert "data: True" in tool(master, "rostopic", "echo", "-n", "1", "/RosAria/motors_state").stdout
    assert "std_srvs/Empty" in tool(master, "rosservice", "type", "/RosAria/enable_motors").stdout


def test_tf_and_tf_static(master, robots, nodes):
    import tf2_ros

    server = robots()
    nodes(server.url, "_odom_frame:=world_odom")
    buffer = tf2_ros.Buffer()
    listener = tf2_ros.TransformListener(buffer)
    try:
        odom = buffer.lookup_transform("world_odom", "base_link", rospy.Time(0), rospy.Duration(5.0))
        assert math.isclose(odom.transform.rotation.w, 1.0, abs_tol=1e-3)  # standing at the origin
        for frame in ("sonar", "bumpers"):
            static = buffer.lookup_transform("base_link", frame, rospy.Time(0), rospy.Duration(5.0))
            assert static.transform.translation.x == 0.0 and static.transform.rotation.w == 1.0
        # through the chain: the sonar frame is placed in odom, which RosAria cannot do
        assert buffer.can_transform("world_odom", "sonar", rospy.Time(0), rospy.Duration(2.0))
    finally:
        listener.unregister()


def test_two_nodes_in_two_namespaces_on_one_master(master, robots, nodes):
    a, b = robots("a"), robots("b")
    nodes(a.url, "__ns:=/r1", "_odom_frame:=r1/odom", "_base_link_frame:=r1/base_link", ns="/r1")
    nodes(b.url, "__ns:=/r2", "~cmd_vel:=/teleop", ns="/r2")  # a remapping, as for any node
    pa, pb = Tap("/r1/RosAria/pose"), Tap("/r2/RosAria/pose")
    time.sleep(1.5)
    assert pa.rate() >= 9.5 and pb.rate() >= 9.5
    assert pa.header("callerid") == "/r1/RosAria" and pb.header("callerid") == "/r2/RosAria"
    pub = rospy.Publisher("/teleop", Twist, queue_size=10)
    wait_until(lambda: pub.get_num_connections() > 0, 5.0, "r2 subscribed to /teleop")
    msg = Twist()
    msg.linear.x = 0.2
    for _ in range(15):
        pub.publish(msg)
        time.sleep(0.1)
    assert b.firmware.velocity[0] > 100 and a.firmware.velocity == (0.0, 0.0)  # only r2 drives
    pub.unregister()
    pa.close()
    pb.close()


# --- the ways out ------------------------------------------------------------------------------


def one_line_exit_2(master, args: list[str], tmp_path: Path, env: dict[str, str] | None = None) -> str:
    forget_params("/RosAria")
    node = NodeProcess(master, args, tmp_path, env=env)
    assert node.proc.wait(30) == 2, node.stderr
    lines = node.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in node.stderr, node.stderr
    return lines[0]


def test_no_master_a_bad_url_or_a_bad_param_is_one_line_and_exit_2(master, robots, tmp_path):
    nowhere = {**master.env, "ROS_MASTER_URI": f"http://127.0.0.1:{free_port()}"}
    assert "no ROS master" in one_line_exit_2(master, ["p3dxsim://x"], tmp_path / "a", env=nowhere)
    assert "socket://127.0.0.1" in one_line_exit_2(master, [f"socket://127.0.0.1:{free_port()}"], tmp_path / "b")
    server = robots()
    line = one_line_exit_2(master, [server.url, "_cmd_vel_timeout:=abc"], tmp_path / "c")
    assert "~cmd_vel_timeout" in line
    assert not server.firmware.commands(Command.ENABLE)  # refused before the robot was opened
    assert "~baud" in one_line_exit_2(master, [server.url, "_baud:=1234"], tmp_path / "d")


def test_ctrl_c_stops_the_robot_and_leaves_nothing_running(master, robots, nodes):
    server = robots()
    node = nodes(server.url)
    firmware = server.firmware
    pub = rospy.Publisher("/RosAria/cmd_vel", Twist, queue_size=10)
    wait_until(lambda: pub.get_num_connections() > 0, 5.0, "the node subscribed")
    msg = Twist()
    msg.linear.x = 0.3
    for _ in range(10):
        pub.publish(msg)
        time.sleep(0.1)
    assert firmware.velocity[0] > 100
    before = time.monotonic()
    code = node.interrupt()
    assert code == 130, node.stderr
    tail = [(c.command, c.arg) for t, c in firmware.commands() if t >= before and c.command != Command.PULSE]
    assert tail[:4] == [(Command.VEL, 0), (Command.RVEL, 0), (Command.ENABLE, 0), (Command.CLOSE, 1)], tail
    lines = node.stderr.strip().splitlines()
    assert len(lines) == 1 and "robot stopped" in lines[0], node.stderr
    assert not group_alive(node.proc.pid)  # nothing of the node's left running
    wait_until(lambda: "/RosAria" not in tool(master, "rosnode", "list").stdout, 5.0, "the node gone from the master")
    pub.unregister()
    wait_until(lambda: firmware.velocity == (0.0, 0.0), 3.0, "the robot standing")


def test_embedded_emulator_needs_no_robot(master, nodes):
    from nav_msgs.msg import Odometry

    nodes("p3dxsim://embedded0")
    pose = Tap("/RosAria/pose")
    wait_until(lambda: len(pose.messages) >= 10, 3.0, "poses from the embedded robot")
    assert pose.rate() >= 9.5 and pose.decoded(Odometry)[-1].header.frame_id == "odom"
    pose.close()



def test_roslaunch_starts_the_shipped_launch_file(master, tmp_path):
    """`ros/p3dx_hil_ros`: roslaunch finds the node type, passes the params and the URL; its Ctrl-C stops both."""
    import os
    import sys

    from ros_harness import REPO

    forget_params("/r1")
    forget_params("/r2")
    env = {**master.env, "ROS_PACKAGE_PATH": os.pathsep.join([str(REPO / "ros"), master.env.get("ROS_PACKAGE_PATH", "")]),
           "P3DX_HIL": str(Path(sys.executable).parent / "p3dx-hil")}
    log = open(tmp_path / "roslaunch.log", "wb")  # noqa: SIM115
    launch = spawn(["roslaunch", "--wait", "p3dx_hil_ros", "two_emulated.launch"], env=env, stdout=log,
                   stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        wait_until(lambda: {"/r1/RosAria/pose", "/r2/RosAria/pose"} <= dict(rospy.get_published_topics()).keys(), 30.0,
                   "both launched nodes publishing")
        assert rospy.get_param("/r2/RosAria/cmd_vel_timeout") == 1.0
        pose = Tap("/r2/RosAria/pose")
        time.sleep(1.0)
        assert pose.rate() >= 9.5
        from nav_msgs.msg import Odometry

        assert pose.decoded(Odometry)[-1].header.frame_id == "r2/odom"
        pose.close()
    finally:
        code = end_group(launch, signal.SIGINT, 20.0)
        log.close()
    text = (tmp_path / "roslaunch.log").read_text()
    assert code == 0 and text.count("robot stopped") == 2, text
    assert not group_alive(launch.pid)


# --- the formation on ROS (run --ros) and its bags (export) ------------------------------------------------


def ticks_rows(run_dir: Path) -> list[dict[str, str]]:
    import csv

    with open(run_dir / "ticks.csv", newline="") as f:
        return list(csv.DictReader(f))


def stamp_ns(header) -> int:
    return header.stamp.secs * 10**9 + header.stamp.nsecs


def test_run_ros_publishes_the_formation_and_keeps_the_run_folder(master, tmp_path):
    """A real-time run of two embedded robots with --ros: what a subscriber gets is what ticks.csv says, stamped
    with the ticks' times; events on /rosout; the run folder whole."""
    import json
    import sys

    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Log
    from std_msgs.msg import Float64
    from tf2_msgs.msg import TFMessage

    taps = {t: Tap(t) for t in ("/r0/RosAria/pose", "/r1/true_pose", "/formation/separation_error", "/rosout", "/tf_static")}
    out, steps = tmp_path / "run", 40
    done = subprocess.run([sys.executable, "-m", "p3dx_hil.cli", "run", "--steps", str(steps), "--no-plot", "--ros",
                           "--out", str(out)], env=master.env, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    rows = ticks_rows(out)
    assert len(rows) == steps and json.loads((out / "summary.json").read_text())["finished"]
    wait_until(lambda: any(b"stop: completed" in m._buff for m in taps["/rosout"].messages), 5.0, "the stop on /rosout")
    poses = taps["/r0/RosAria/pose"].decoded(Odometry)
    assert len(poses) >= steps - 10, f"{len(poses)} of {steps} poses (a subscriber connects after the advertise)"
    first = None
    for odom in poses:
        row = rows[odom.header.seq - 1]  # seq: the tick's step
        assert (odom.pose.pose.position.x, odom.pose.pose.position.y) == (float(row["r0.x"]), float(row["r0.y"]))
        assert odom.header.frame_id == "r0/odom" and odom.child_frame_id == "r0/base_link"
        first = first or (stamp_ns(odom.header), float(row["t"]))
        assert abs(stamp_ns(odom.header) - first[0] - round((float(row["t"]) - first[1]) * 1e9)) <= 2  # the tick's time
    truths = taps["/r1/true_pose"].decoded(PoseStamped)
    assert truths and all(p.pose.position.x == float(rows[p.header.seq - 1]["r1.true_x"]) for p in truths)
    errors = [m.data for m in taps["/formation/separation_error"].decoded(Float64)]
    column = [float(r["separation_error"]) for r in rows]
    assert errors and errors == column[len(column) - len(errors):]
    logs = [m for m in taps["/rosout"].decoded(Log) if m.name == "/p3dx_hil" and m.msg == "stop: completed"]
    assert logs and logs[0].level == Log.WARN
    static = taps["/tf_static"].decoded(TFMessage)
    assert [t.child_frame_id for t in static[0].transforms] == ["r0/odom", "r1/odom"]
    assert taps["/tf_static"].header("latching") == "1"
    for tap in taps.values():
        tap.close()


def test_export_bag_reads_with_rosbag_info_and_plays_with_rosbag_play(master, tmp_path):
    """The ROS 1 bag of a run folder, read by ROS 1's own rosbag: info's topics and counts, play's messages."""
    import sys

    import yaml
    from nav_msgs.msg import Odometry

    pytest.importorskip("rosbags", reason="rosbags not installed (pip install -e '.[ros,test]')")
    out, bag, steps = tmp_path / "run", tmp_path / "run.bag", 30
    for argv in (["run", "--fast", "--steps", str(steps), "--no-plot", "--out", str(out)],
                 ["export", str(out), "--bag", str(bag)]):
        done = subprocess.run([sys.executable, "-m", "p3dx_hil.cli", *argv], env=master.env, capture_output=True, text=True,
                              timeout=120, check=False)
        assert done.returncode == 0, done.stderr[-2000:]
    info = yaml.safe_load(tool(master, "rosbag", "info", "--yaml", str(bag)).stdout)
    topics = {t["topic"]: (t["type"], t["messages"]) for t in info["topics"]}
    assert topics["/r0/RosAria/pose"] == ("nav_msgs/Odometry", steps)
    assert topics["/formation/separation_error"] == ("std_msgs/Float64", steps)
    assert topics["/tf"] == ("tf2_msgs/TFMessage", steps) and topics["/tf_static"] == ("tf2_msgs/TFMessage", 1)
    assert topics["/rosout"][0] == "rosgraph_msgs/Log"
    assert info["messages"] == sum(n for _, n in topics.values())
    tap = Tap("/r0/RosAria/pose")
    play = tool(master, "rosbag", "play", "-d", "1.5", str(bag), timeout=60)
    assert play.returncode == 0, play.stderr[-2000:]
    wait_until(lambda: len(tap.messages) == steps, 5.0, f"{steps} poses from rosbag play")
    rows = ticks_rows(out)
    assert [o.pose.pose.position.x for o in tap.decoded(Odometry)] == [float(r["r0.x"]) for r in rows]
    tap.close()
