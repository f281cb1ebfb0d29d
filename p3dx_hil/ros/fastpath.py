"""rospy's publishing without its thread hop, still never blocking: each message goes straight into the
subscriber's socket when it fits whole, and through rospy's writer thread only when it does not.

A rospy Publisher with a `queue_size` gives each subscriber connection a writer thread
(`QueuedConnection`): `publish()` queues the bytes and that thread writes them, so every message waits for a
thread switch, and on a loaded host for a CPU (measured by `benchmarks/bench_ros.py --trace`). With
`queue_size=None` `publish()` writes in the caller's thread with a blocking `sendall`: one subscriber that
stops reading (`rostopic echo | less`) would stall the caller, and every topic after it, once its socket
buffers fill. `DirectFirstConnection` keeps rospy's queue and thread and tries first a non-blocking `send`
in the caller's thread whenever nothing is queued or being written: with a subscriber that reads, the message
is in the kernel before `publish()` returns; a full socket takes what fits and the writer thread writes the
rest, and what follows, as rospy would (its queue limit, its error handling). Its sockets get TCP_NODELAY:
a node that writes each message whole in one `send` has nothing for Nagle to coalesce.

`install()` puts it in place of rospy's class for every Publisher made afterwards in this process.
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

import rospy.topics
from rospy.impl.tcpros_pubsub import QueuedConnection


class DirectFirstConnection(QueuedConnection):
    """A `QueuedConnection` whose `write_data` sends at once, without blocking, when the line is free."""

    # rospy's own attributes (set by its constructor; rospy has no type hints)
    _connection: Any  # the TCPROS transport
    _queue: list[bytes]
    _queue_size: int
    _error: BaseException | None
    _lock: threading.Lock
    _cond_data_available: threading.Condition

    def __init__(self, connection: Any, queue_size: int) -> None:
        # before rospy's constructor, which starts the writer thread
        self._writing = False  # the writer thread holds bytes it has not finished writing
        self._rest: bytes | None = None  # the part of a message a non-blocking send left: written first
        super().__init__(connection, queue_size)
        sock = getattr(connection, "socket", None)
        if sock is not None and sock.family in (socket.AF_INET, socket.AF_INET6):
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:  # a socket going away: the writes will say so
                pass

    def write_data(self, data: bytes) -> bool:
        with self._lock:
            if self._error:  # as rospy's: an error of the writer thread is raised to the publisher once
                error, self._error = self._error, None
                raise error
            if not self._queue and not self._writing and self._rest is None:
                sent = self._send_now(data)
                if sent == len(data):
                    return True
                if sent:
                    self._rest = data[sent:]  # never dropped by the queue's limit: the stream would break
                    self._cond_data_available.notify()
                    return True
            if self._queue_size > 0 and len(self._queue) == self._queue_size:
                del self._queue[0]
            self._queue.append(data)
            self._cond_data_available.notify()
        time.sleep(0)  # as rospy's: let the writer thread have the GIL
        return True

    def _send_now(self, data: bytes) -> int:
        """Bytes of `data` the socket took at once (0: it took none, is not a plain blocking socket, or failed:
        the writer thread then meets the failure and handles it as rospy does)."""
        transport = self._connection
        sock = getattr(transport, "socket", None)
        if sock is None or transport.done or sock.gettimeout() is not None:
            return 0
        try:
            sent = sock.send(data, socket.MSG_DONTWAIT)
        except OSError:
            return 0
        transport.stat_bytes += sent
        if sent == len(data):
            transport.stat_num_msg += 1
        return sent

    def _run(self) -> None:
        """rospy's writer loop, with the rest of a partial send first and `_writing` while it writes."""
        while not self._connection.done:
            with self._lock:
                while not self._queue and self._rest is None and not self._connection.done:
                    self._cond_data_available.wait()
                batch = ([self._rest] if self._rest is not None else []) + self._queue
                self._rest, self._queue = None, []
                self._writing = bool(batch)
            for data in batch:
                try:
                    self._connection.write_data(data)
                except Exception as exc:
                    with self._lock:
                        self._error = exc
            with self._lock:
                self._writing = False


def install() -> None:
    """Every Publisher with a queue_size made from now on in this process sends direct-first."""
    rospy.topics.QueuedConnection = DirectFirstConnection
