"""`p3dx-hil ros` latency, end to end through real ROS: SIP arrival -> pose received, cmd_vel -> VEL on the wire.

    .venv-ros/bin/python benchmarks/bench_ros.py [--sips 1000] [--cmd-hz 20]

Starts a roscore on a free port, an emulated P3-DX on a free TCP port (in this process, so its command log is the
wire), and the node as its own process (`python -m p3dx_hil.cli ros socket://...`); this process is a rospy node
that subscribes to the pose (tcp_nodelay) and publishes cmd_vel. Two figures, p50/p99/max over `--sips` SIPs:

- pose: the subscriber's receipt (wall clock) minus the pose's stamp, which is the SIP's arrival at the node on the
  same host clock: the node's filter and publishing, TCPROS and the subscriber's decoding; goal p99 <= 2 ms.
- cmd_vel: the robot's receipt of the VEL (its command log, monotonic clock) minus the moment just before this
  process published that cmd_vel (each message a distinct speed, matched on the wire): rospy's publishing, TCPROS,
  the node's callback, the clamp and the write, the emulator's read; goal p99 <= 5 ms.

Both are upper bounds on the node's own part. Needs ROS 1 (a venv from /usr/bin/python3 --system-site-packages).

`--trace`: the node runs under `benchmarks/support/ros_trace.py`, which notes the monotonic time at each stage of every
pose in the node (SIP arrival, picked up, built, published, socket write begun and ended); this process notes the
bytes' arrival (the receiving thread's `recv`), the decoded message and the callback. Printed per stage: what the
node controls (SIP arrival -> the pose written to the socket) apart from rospy's transport to this subscriber.

`--quick`: the suite's short mode (tests/test_benchmarks.py, which skips it where rospy is missing): 50 SIPs, traced.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from drivers.sip import Command
from mock_robot import Firmware, RobotSettings
from mock_robot.tcp import TcpRobotServer
from ros_harness import Master, NodeProcess


def figures(name: str, seconds: list[float], goal_ms: float) -> None:
    ms = np.array(seconds) * 1000.0
    p50, p99 = np.percentile(ms, [50, 99])
    verdict = "meets" if p99 <= goal_ms else "MISSES"
    print(f"{name:<28} n={len(ms):5d}  p50 {p50:6.3f} ms  p99 {p99:6.3f} ms  max {ms.max():7.3f} ms  "
          f"({verdict} the goal p99 <= {goal_ms:g} ms)")


REQUIRES = ("rospy",)  # tests/test_benchmarks.py skips this script where these are not importable
TRACER = Path(__file__).resolve().parent / "support" / "ros_trace.py"  # not a benchmark: the traced node
# the stages of a pose, in order: the node's (ros_trace.py) then this subscriber's (trace_subscriber)
STAGES = ("arrived", "picked", "filtered", "built", "queued", "send", "sent", "recv", "decoded", "callback")


def trace_subscriber(records: dict[str, dict[str, float]]) -> None:
    """Note, per pose stamp, when its bytes came off the socket (the last `recv` before it was decoded), when
    rospy had decoded it and (in the callback) when it was handed over, on the monotonic clock."""
    from nav_msgs.msg import Odometry
    from rospy.impl import tcpros_base

    last_recv: dict[int, float] = {}
    original_recv, original_once = tcpros_base.recv_buff, tcpros_base.TCPROSTransport.receive_once

    def recv_buff(sock, b, buff_size):  # type: ignore[no-untyped-def]
        n = original_recv(sock, b, buff_size)
        last_recv[id(sock)] = time.monotonic()
        return n

    def receive_once(self):  # type: ignore[no-untyped-def]
        sock = self.socket
        msgs = original_once(self)
        decoded = time.monotonic()
        for m in msgs:
            if isinstance(m, Odometry):
                stamp = m.header.stamp
                records.setdefault(f"{stamp.secs}.{stamp.nsecs:09d}", {}).update(
                    recv=last_recv.get(id(sock), decoded), decoded=decoded)
        return msgs

    tcpros_base.recv_buff = recv_buff
    tcpros_base.TCPROSTransport.receive_once = receive_once


def stage_figures(node: dict[str, dict[str, float]], here: dict[str, dict[str, float]], keys: list[str]) -> None:
    """p50/p99/max of each stage and of the node's part, the transport's and the whole, over `keys`."""
    rows = [{**node.get(k, {}), **here.get(k, {})} for k in keys]
    rows = [r for r in rows if all(s in r for s in STAGES)]
    if not rows:
        print("trace: no pose had every stage")
        return
    print(f"trace: {len(rows)} poses with every stage (ms, monotonic clock):")
    spans = [(f"{a} -> {b}", a, b) for a, b in itertools.pairwise(STAGES)]
    # the pose is in the subscriber's socket once the send has begun and the kernel has taken it (on loopback, before
    # the call returns): arrived -> send is the node's part without the wait a preempted send may add after that
    spans += [("node: arrived -> send", "arrived", "send"), ("node: arrived -> sent", "arrived", "sent"),
              ("transport: sent -> callback", "sent", "callback"),
              ("whole: arrived -> callback", "arrived", "callback")]
    for name, a, b in spans:
        ms = np.array([r[b] - r[a] for r in rows]) * 1000.0
        p50, p99 = np.percentile(ms, [50, 99])
        print(f"  {name:<30} p50 {p50:6.3f}  p99 {p99:6.3f}  max {ms.max():7.3f}")
    cpu = np.array([r["cpu"] for r in rows if "cpu" in r]) * 1000.0  # one thread from picked to sent: its CPU time
    if len(cpu):
        p50, p99 = np.percentile(cpu, [50, 99])
        print(f"  {'node CPU: picked -> sent':<30} p50 {p50:6.3f}  p99 {p99:6.3f}  max {cpu.max():7.3f}  "
              f"({len(cpu)} poses: the thread's CPU time, without its waits for a CPU)")

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--sips", type=int, default=1000, help="poses (and about as many cmd_vels) to measure")
    ap.add_argument("--cmd-hz", type=float, default=10.0, help="cmd_vel rate")
    ap.add_argument("--quick", action="store_true", help="the suite's short mode: 50 SIPs, --trace")
    ap.add_argument("--trace", action="store_true", help="time each stage of the pose, in the node and here")
    args = ap.parse_args()
    if args.quick:
        args.sips, args.trace = 50, True  # traced too: the tracer is run by the suite, so it cannot rot

    import rospy
    from geometry_msgs.msg import Twist
    from nav_msgs.msg import Odometry

    with tempfile.TemporaryDirectory() as tmp:
        master = Master(Path(tmp) / "roshome")
        server = TcpRobotServer(Firmware(RobotSettings(name="bench"), log_limit=200_000)).start()
        trace_path = Path(tmp) / "trace.json"
        command = [sys.executable, str(TRACER), str(trace_path)] if args.trace else None
        node = NodeProcess(master, [server.url], Path(tmp) / "node", command=command)
        here: dict[str, dict[str, float]] = {}
        keys: list[str] = []
        if args.trace:
            trace_subscriber(here)
        try:
            os.environ.update(ROS_MASTER_URI=master.uri, ROS_HOME=master.env["ROS_HOME"], ROS_IP="127.0.0.1")
            rospy.init_node("bench_ros", argv=["bench"], anonymous=True, disable_signals=True)
            sys.setswitchinterval(0.0005)  # as the node does: this process's rospy threads hand over the GIL quickly
            node.wait_ready(master)
            pose_lat: list[float] = []
            lock = threading.Lock()

            def on_pose(msg: Odometry) -> None:
                got, mono = time.time(), time.monotonic()
                stamp = msg.header.stamp
                with lock:
                    pose_lat.append(got - stamp.to_sec())
                    if args.trace:
                        k = f"{stamp.secs}.{stamp.nsecs:09d}"
                        here.setdefault(k, {})["callback"] = mono
                        keys.append(k)

            rospy.Subscriber("/RosAria/pose", Odometry, on_pose, tcp_nodelay=True, queue_size=100)
            pub = rospy.Publisher("/RosAria/cmd_vel", Twist, queue_size=10, tcp_nodelay=True)
            while pub.get_num_connections() == 0:
                time.sleep(0.05)
            time.sleep(1.0)
            with lock:
                pose_lat.clear()  # from here on
                keys.clear()
            sent: list[tuple[float, int]] = []
            period, k, start = 1.0 / args.cmd_hz, 0, time.monotonic()
            while len(pose_lat) < args.sips:
                k = k % 399 + 1  # 1..399 mm/s: each cmd_vel a distinct VEL for a while (inside the clamp)
                msg = Twist()
                msg.linear.x = k / 1000.0
                t = time.monotonic()
                pub.publish(msg)
                sent.append((t, k))
                time.sleep(max(0.0, start + len(sent) * period - time.monotonic()))
            wire = [(t, c.int_arg()) for t, c in server.firmware.commands(Command.VEL)]
            cmd_lat, i = [], 0
            for t_pub, mm in sent:  # the first VEL of that speed after it was published
                while i < len(wire) and not (wire[i][0] >= t_pub and wire[i][1] == mm):
                    i += 1
                if i < len(wire):
                    cmd_lat.append(wire[i][0] - t_pub)
            span = time.monotonic() - start
            print(f"{len(pose_lat)} poses in {span:.1f} s ({len(pose_lat) / span:.2f} Hz); {len(sent)} cmd_vels at "
                  f"{args.cmd_hz:g} Hz, {len(cmd_lat)} found on the wire; load average {os.getloadavg()[0]:.1f}")
            figures("SIP arrival -> pose received", pose_lat[: args.sips], 2.0)
            figures("cmd_vel -> VEL on the wire", cmd_lat, 5.0)
        finally:
            rospy.signal_shutdown("bench done")
            node.interrupt()
            server.stop()
            master.stop()
        if args.trace:
            stage_figures(json.loads(trace_path.read_text()), here, keys[: args.sips])


if __name__ == "__main__":
    main()
