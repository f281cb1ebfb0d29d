"""A ROS 1 node with RosAria's interface on the pure-Python driver: a drop-in for `rosaria RosAria`.

The same private topics, types, latching, rates, services and parameters as RosAria
(`shared/research/rosaria.md`), published from each SIP in RosAria's order. Where RosAria errs this
node does not: `~cmd_vel_timeout` is the threshold (RosAria hard-codes 0.6 s behind a 0.1 s timer); the
pose carries the project's filter's covariance (RosAria's are zero); `/tf_static` places the `sonar` and
`bumpers` frames on `base_link`; a cmd_vel that is not finite is dropped and the robot commanded to
zero. Stamps are each SIP's arrival on the host clock, not the time of publishing. The velocity clamp
(+/-0.4) is the driver's, untouched.

Threads: the driver's reader thread publishes each SIP as it decodes it (`P3dx.on_sample`): no thread
switch between a SIP's arrival and its pose in the subscribers' sockets, which `fastpath` writes without
rospy's writer thread and without ever blocking (a subscriber that stops reading cannot stall the reader,
which keeps the robot alive). `spin` (the caller's thread) watches the link and ends the node on a fault
or on a failure to publish; rospy's thread runs the cmd_vel callback and the services; one watchdog thread
commands zero once the last cmd_vel is `~cmd_vel_timeout` old. Where the pose's time goes, measured:
`benchmarks/bench_ros.py --trace` (docs/ros.md).
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable

import rospy
from geometry_msgs.msg import Point32, TransformStamped, Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud, PointCloud2, PointField
from std_msgs.msg import Bool, Float32, Float64, Int8
from std_srvs.srv import Empty, EmptyResponse
from tf2_msgs.msg import TFMessage

from drivers.clock import Clock, WallClock
from drivers.decoder import Sample
from drivers.errors import LinkFault, P3dxError
from drivers.health import LinkState
from drivers.robot import P3dx
from drivers.sip import Command
from p3dx_hil.core.estimation import FilterNoise, OdometryFilter
from p3dx_hil.ros import convert, fastpath
from p3dx_hil.ros.messages import bumper_state_class
from p3dx_hil.ros.params import NodeParams

log = logging.getLogger(__name__)

WAIT_S = 0.1  # the publishing loop looks at the link this often when no SIP comes
STALE_WARN_S = 5.0  # at most one warning this often while the link is stale


def calibrate(robot: P3dx, params: NodeParams) -> None:
    """TicksMM, DriftFactor, RevCount onto the robot where given (RosAria's readParameters)."""
    for command, value in ((Command.TICKSMM, params.ticks_mm), (Command.DRIFTFACTOR, params.drift_factor),
                           (Command.REVCOUNT, params.rev_count)):
        if value is not None:
            rospy.loginfo("setting the robot's %s to %d", command.name, value)
            robot.calibrate(command, value)


class RosAriaNode:
    """RosAria's publishers, subscriber and services for one connected `P3dx`; `spin` until shut down."""

    def __init__(self, robot: P3dx, params: NodeParams, *, clock: Clock | None = None,
                 noise: FilterNoise | None = None) -> None:
        self.robot, self.params = robot, params
        self._clock = clock or WallClock()
        self._filter = OdometryFilter(noise or FilterNoise())
        assert robot.params is not None, "connect the robot first"
        self._sonar = convert.SonarRing(range_conv_mm=robot.params.range_conv_mm)
        self._sonar_on = False  # what was last sent (the driver sends SONAR 0 on connect, as RosAria)
        self._motors: bool | None = None  # the last motors_state published
        self._recharge = -2  # RosAria's initial value: the first SIP publishes
        self._closing = threading.Event()
        self._wake = threading.Event()  # a cmd_vel arrived: the watchdog re-arms
        self._command_lock = threading.Lock()  # cmd_vel and the watchdog's zero never interleave
        self._last_command: float | None = None  # clock time of the last finite cmd_vel
        self._zeroed = True  # the watchdog has nothing to stop
        self.published = 0  # SIPs published
        self.missed = 0  # SIPs the decoder counted that the node never published (none expected)
        self._last_seq = 0
        self._stale_warned = -math.inf

        self._failure: BaseException | None = None  # what publishing on the reader thread failed with
        self._failed = threading.Event()

        p = params
        fastpath.install()  # before the publishers: their connections send direct-first
        self._pose = rospy.Publisher("~pose", Odometry, queue_size=1000)
        self._tf = rospy.Publisher("/tf", TFMessage, queue_size=100)
        self._tf_static = rospy.Publisher("/tf_static", TFMessage, queue_size=1, latch=True)
        self._bumpers = rospy.Publisher("~bumper_state", bumper_state_class(), queue_size=1000)
        self._voltage = rospy.Publisher("~battery_voltage", Float64, queue_size=1000)
        self._soc = rospy.Publisher("~battery_state_of_charge", Float32, queue_size=100)  # a p3dx reports none
        self._recharge_pub = rospy.Publisher("~battery_recharge_state", Int8, queue_size=5, latch=True)
        self._motors_pub = rospy.Publisher("~motors_state", Bool, queue_size=5, latch=True)
        self._sonar_pub = rospy.Publisher("~sonar", PointCloud, queue_size=50)
        self._sonar2_pub = rospy.Publisher("~sonar_pointcloud2", PointCloud2, queue_size=50)
        self._services = [rospy.Service("~enable_motors", Empty, self._enable_motors),
                          rospy.Service("~disable_motors", Empty, self._disable_motors)]
        self._publish_static(p)
        self._cmd_vel = rospy.Subscriber("~cmd_vel", Twist, self._on_cmd_vel, queue_size=1, tcp_nodelay=True)
        self._watchdog: threading.Thread | None = None
        if p.watchdog is not None:
            self._watchdog = threading.Thread(target=self._watch, name="cmd_vel watchdog", daemon=True)
            self._watchdog.start()
        else:
            rospy.logwarn("~cmd_vel_timeout %g: the cmd_vel watchdog is off; the last cmd_vel holds until replaced",
                          p.cmd_vel_timeout)

    # --- publishing, one SIP at a time ---------------------------------------------------------

    def spin(self, until: Callable[[], bool] | None = None) -> None:
        """Publish each SIP, on the driver's reader thread as it arrives, until rospy shuts down (or `until()`);
        a link fault ends it with LinkFault, a failure to publish with that failure."""
        stop = until or (lambda: False)
        self.robot.on_sample = self._on_sample
        try:
            while not rospy.is_shutdown() and not stop():
                if self._failed.wait(WAIT_S) and self._failure is not None:
                    raise self._failure
                self._check_link()
        finally:
            self.robot.on_sample = None

    def _on_sample(self, sample: Sample) -> None:
        """The reader thread's SIP, published at once. Never raises (an exception here would be taken for a
        link fault): a failure is handed to `spin`, which ends the node with it."""
        if self._failure is not None or self._closing.is_set() or rospy.is_shutdown() or sample.seq == self._last_seq:
            return
        self.missed += max(0, sample.seq - self._last_seq - 1) if self._last_seq else 0
        self._last_seq = sample.seq
        try:
            self.publish(sample)
        except Exception as exc:
            if not rospy.is_shutdown():  # rospy closes its topics as it shuts down: not a failure
                self._failure = exc
                self._failed.set()

    def _check_link(self) -> None:
        state = self.robot.health.state
        if state in (LinkState.FAULT, LinkState.CLOSED):
            raise LinkFault(f"{self.robot.name}: {self.robot.fault or 'link ' + str(state)}")
        now = self._clock.now()
        if state is LinkState.STALE and now - self._stale_warned > STALE_WARN_S:
            self._stale_warned = now
            rospy.logwarn("%s: no SIP for %.1f s: nothing to publish", self.robot.name, self.robot.health.last_sip_age or 0.0)

    def stamp(self, received_at: float) -> rospy.Time:
        """The SIP's arrival on the host clock, as ROS time."""
        age = max(self._clock.now() - received_at, 0.0)
        return rospy.get_rostime() - rospy.Duration.from_sec(age)

    def publish(self, sample: Sample) -> None:
        """Everything of one SIP, in RosAria's order: pose, tf, bumpers, voltage, (charge), recharge, motors, sonar."""
        p, sip = self.params, sample.sip
        stamp = self.stamp(sample.received_at)
        state = self._filter.update(sample.odometry, sample.received_at)
        qx, qy, qz, qw = convert.yaw_quaternion(state.theta)

        odom = Odometry()
        odom.header.stamp, odom.header.frame_id, odom.child_frame_id = stamp, p.odom_frame, p.base_link_frame
        pose = odom.pose.pose
        pose.position.x, pose.position.y = state.x, state.y
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = qx, qy, qz, qw
        odom.pose.covariance, odom.twist.covariance = convert.covariances(state.covariance)
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = state.v, state.omega
        self._pose.publish(odom)  # first: it is what a controller waits for

        t = TransformStamped()
        t.header.stamp, t.header.frame_id, t.child_frame_id = stamp, p.odom_frame, p.base_link_frame
        t.transform.translation.x, t.transform.translation.y = state.x, state.y
        r = t.transform.rotation
        r.x, r.y, r.z, r.w = qx, qy, qz, qw
        self._tf.publish(TFMessage([t]))

        bumpers = self._bumpers.data_class()
        bumpers.header.stamp, bumpers.header.frame_id = stamp, p.bumpers_frame
        bumpers.front_bumpers, bumpers.rear_bumpers = convert.bumpers(sip.stall_bumpers)
        self._bumpers.publish(bumpers)

        self._voltage.publish(Float64(sip.battery_volts))
        recharge = convert.charge_state(sip)
        if recharge != self._recharge:
            self._recharge = recharge
            self._recharge_pub.publish(Int8(recharge))
        if sip.motors_enabled != self._motors:
            self._motors = sip.motors_enabled
            rospy.loginfo("motors %s", "enabled" if self._motors else "disabled")
            self._motors_pub.publish(Bool(self._motors))
        self._publish_sonar(sample, stamp)
        self.published += 1

    def _publish_sonar(self, sample: Sample, stamp: rospy.Time) -> None:
        """Only while someone listens: the first subscriber of either topic switches the sonar on, the
        last to leave switches it off (RosAria's sonarConnectCb, here looked at once a SIP)."""
        want_cloud, want_cloud2 = self._sonar_pub.get_num_connections() > 0, self._sonar2_pub.get_num_connections() > 0
        want = want_cloud or want_cloud2
        if want != self._sonar_on:
            self.robot.set_sonar(want)
            self._sonar_on = want
            self._sonar.clear()
            rospy.loginfo("sonar %s", "on: a subscriber came" if want else "off: no subscriber left")
            return  # this SIP was made before the switch
        if not want:
            return
        self._sonar.update(sample.sip.sonars)
        points = self._sonar.points()
        if want_cloud:
            cloud = PointCloud()
            cloud.header.stamp, cloud.header.frame_id = stamp, self.params.sonar_frame
            cloud.points = [Point32(x, y, 0.0) for x, y in points]
            self._sonar_pub.publish(cloud)
        if want_cloud2:
            self._sonar2_pub.publish(self._cloud2(points, stamp))

    def _cloud2(self, points: list[tuple[float, float]], stamp: rospy.Time) -> PointCloud2:
        """As sensor_msgs' convertPointCloudToPointCloud2: x, y, z float32, 12 bytes a point, one row."""
        import struct

        msg = PointCloud2()
        msg.header.stamp, msg.header.frame_id = stamp, self.params.sonar_frame
        msg.height, msg.width = 1, len(points)
        msg.fields = [PointField(name, 4 * i, PointField.FLOAT32, 1) for i, name in enumerate("xyz")]
        msg.is_bigendian, msg.point_step, msg.row_step, msg.is_dense = False, 12, 12 * len(points), False
        msg.data = b"".join(struct.pack("<fff", x, y, 0.0) for x, y in points)
        return msg

    def _publish_static(self, p: NodeParams) -> None:
        """`sonar` and `bumpers` on `base_link`, latched: RosAria names these frames but never places them.
        Both coincide with base_link: the sonar points are robot-local already (ARIA's local readings)."""
        transforms = []
        for child in (p.sonar_frame, p.bumpers_frame):
            t = TransformStamped()
            t.header.stamp, t.header.frame_id, t.child_frame_id = rospy.get_rostime(), p.base_link_frame, child
            t.transform.rotation.w = 1.0
            transforms.append(t)
        self._tf_static.publish(TFMessage(transforms))

    # --- commands ------------------------------------------------------------------------------

    def _on_cmd_vel(self, msg: Twist) -> None:
        values = (msg.linear.x, msg.linear.y, msg.linear.z, msg.angular.x, msg.angular.y, msg.angular.z)
        finite = all(math.isfinite(v) for v in values)
        if not finite:
            rospy.logwarn("cmd_vel (%g, %g) is not finite: dropped, the robot commanded to zero", msg.linear.x, msg.angular.z)
        v, w = (msg.linear.x, msg.angular.z) if finite else (0.0, 0.0)
        with self._command_lock:
            if self._closing.is_set():
                return
            if finite:
                self._last_command, self._zeroed = self._clock.now(), False
            self._command(v, w)
        self._wake.set()

    def _command(self, v: float, w: float) -> None:
        try:
            self.robot.set_velocity(v, w)  # THE clamp, in the driver
        except P3dxError as exc:  # the publishing loop ends the node on a fault; here it is one warning
            rospy.logwarn_throttle(1.0, f"cmd_vel not sent: {exc}")

    def _watch(self) -> None:
        """Command zero once, `~cmd_vel_timeout` after the last cmd_vel (the threshold is the parameter's)."""
        timeout = self.params.watchdog
        assert timeout is not None
        while not self._closing.is_set():
            self._wake.clear()  # before reading: a cmd_vel after this wakes the wait below
            with self._command_lock:
                due = None if self._zeroed or self._last_command is None else self._last_command + timeout
                now = self._clock.now()
                if due is not None and now >= due:
                    self._command(0.0, 0.0)
                    self._zeroed = True
                    rospy.logdebug("no cmd_vel for %.3f s: robot commanded to zero", now - (self._last_command or now))
                    continue
            self._wake.wait(None if due is None else due - now)

    def _enable_motors(self, _request: object) -> EmptyResponse:
        rospy.loginfo("enable motors request")
        self._motors_request(True)
        return EmptyResponse()

    def _disable_motors(self, _request: object) -> EmptyResponse:
        rospy.loginfo("disable motors request")
        self._motors_request(False)
        return EmptyResponse()

    def _motors_request(self, on: bool) -> None:
        with self._command_lock:
            try:
                self.robot.set_motors(on)
            except P3dxError as exc:
                rospy.logwarn(f"motors not {'enabled' if on else 'disabled'}: {exc}")
            self._zeroed = True  # the command is zero now: nothing for the watchdog to stop

    # --- the way out ---------------------------------------------------------------------------

    def close(self) -> None:
        """Stop the robot first (VEL 0, RVEL 0, ENABLE 0, CLOSE, at once), then take the node's parts down
        and wait for the robot to show it took the stop. Idempotent, never raises."""
        with self._command_lock:
            self._closing.set()
        self.robot.halt()
        self._wake.set()
        for part in (self._cmd_vel, *self._services):
            try:
                part.shutdown() if hasattr(part, "shutdown") else part.unregister()
            except Exception as exc:  # taking down ROS parts must not keep the robot open
                log.debug("closing %s: %s", part, exc)
        if self._watchdog is not None:
            self._watchdog.join(timeout=1.0)
        self.robot.close()
