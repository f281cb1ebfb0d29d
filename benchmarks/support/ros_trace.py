"""`p3dx-hil ros` with timestamps at each stage of a pose's way out, for `bench_ros.py --trace`.

    python benchmarks/support/ros_trace.py TRACE.json [ros args...]

Runs the node exactly as `python -m p3dx_hil.cli ros ...` does, with wrappers (no change to the node's
code) that note `time.monotonic()` (one clock for every process of the host, the clock of the SIP's
`received_at`) at each stage of every pose, keyed by the pose's stamp:

- `arrived`: the SIP's arrival, as the driver's reader thread stamped it (`Sample.received_at`);
- `picked`: the node's publishing code starts on that SIP (after the hop from the reader thread, if any);
- `filtered`: the odometry filter has taken the SIP (`OdometryFilter.update` returned);
- `built`: the Odometry is built and handed to `Publisher.publish` (quaternion, covariances, fields);
- `queued`: `publish` returned (serialized; with a `queue_size` handed to the connection's writer thread);
- `send`, `sent`: the socket write of the pose began, ended (in whichever thread wrote it: rospy's writer
  thread's `sendall`, or the node's direct non-blocking `send`, `p3dx_hil.ros.fastpath`).

Where picked and sent are on one thread (the node publishing from the reader thread, the socket taking the
pose at once), `cpu` is that thread's CPU time between them: the node's own work, without its waits for a CPU.

The wrappers cost a few microseconds each; they are what the bench's `--trace` figures carry on top of an
untraced run. The records go to TRACE.json when the node exits.
"""

from __future__ import annotations

import atexit
import json
import struct
import sys
import threading
import time
from typing import Any

RECORDS: dict[str, dict[str, float]] = {}  # "secs.nsecs" of the stamp -> stage -> monotonic seconds


def key(secs: int, nsecs: int) -> str:
    return f"{secs}.{nsecs:09d}"


def install(path: str) -> None:
    """Wrap the node's publish, the pose publisher and TCPROS's socket write; dump RECORDS at exit."""
    from rospy.impl import tcpros_base
    from rospy.topics import Publisher

    from p3dx_hil.ros import node as node_module

    now = time.monotonic
    node_class: Any = node_module.RosAriaNode
    current: dict[str, Any] = {}

    def dump() -> None:
        with open(path, "w") as f:
            json.dump(RECORDS, f)

    atexit.register(dump)

    # one entry point names the SIP whatever the node's structure: the stamp it computes from received_at
    original_stamp = node_class.stamp

    def stamp(self: Any, received_at: float) -> Any:
        picked, cpu = now(), time.thread_time()
        out = original_stamp(self, received_at)
        record = RECORDS.setdefault(key(out.secs, out.nsecs), {})
        record.update(arrived=received_at, picked=picked, cpu_from=cpu, thread=threading.get_ident())
        current["record"] = record
        return out

    node_class.stamp = stamp

    from p3dx_hil.core import estimation

    original_update = estimation.OdometryFilter.update

    def update(self: Any, *args: Any, **kwargs: Any) -> Any:
        out = original_update(self, *args, **kwargs)
        record = current.get("record")
        if record is not None:
            record["filtered"] = now()
        return out

    estimation.OdometryFilter.update = update  # type: ignore[method-assign]

    original_publish = Publisher.publish

    def publish(self: Any, *args: Any, **kwargs: Any) -> Any:
        if not self.resolved_name.endswith("/pose"):
            return original_publish(self, *args, **kwargs)
        record = current.get("record")
        built = now()
        out = original_publish(self, *args, **kwargs)
        if record is not None:
            record.update(built=built, queued=now())
        return out

    Publisher.publish = publish  # type: ignore[method-assign]

    original_write = tcpros_base.TCPROSTransport.write_data

    def write_data(self: Any, data: bytes) -> Any:
        if not self.name.endswith("/pose") or len(data) < 16:
            return original_write(self, data)
        send = now()
        out = original_write(self, data)
        sent = now()
        secs, nsecs = struct.unpack_from("<II", data, 8)  # length, then Header: seq, stamp secs, nsecs
        RECORDS.setdefault(key(secs, nsecs), {}).update(send=send, sent=sent)
        return out

    tcpros_base.TCPROSTransport.write_data = write_data  # type: ignore[method-assign]

    # the node's direct-first connections write without TCPROSTransport.write_data when the socket takes it all
    try:
        from p3dx_hil.ros import fastpath
    except ImportError:  # a checkout from before it (the bench's "before" figures): rospy's own writes only
        return

    original_send = fastpath.DirectFirstConnection._send_now

    def send_now(self: Any, data: bytes) -> int:
        if not self._connection.name.endswith("/pose") or len(data) < 16:
            return original_send(self, data)
        send = now()
        out = original_send(self, data)
        if out == len(data):
            sent, cpu = now(), time.thread_time()
            secs, nsecs = struct.unpack_from("<II", data, 8)
            record = RECORDS.setdefault(key(secs, nsecs), {})
            record.update(send=send, sent=sent)
            if record.get("thread") == threading.get_ident():  # picked to sent on one thread: its CPU time
                record["cpu"] = cpu - record["cpu_from"]
        return out

    fastpath.DirectFirstConnection._send_now = send_now  # type: ignore[method-assign]


def main() -> int:
    path, args = sys.argv[1], sys.argv[2:]
    sys.argv = ["p3dx-hil", "ros", *args]
    install(path)
    from p3dx_hil.cli import main as cli_main

    return cli_main()


if __name__ == "__main__":
    sys.exit(main())
