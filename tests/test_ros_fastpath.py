"""`p3dx_hil.ros.fastpath`: a message goes straight into a socket that takes it, a socket that does not never
blocks the publisher, and what reaches the subscriber is rospy's stream, whole messages in order (with a queue
limit: the oldest whole messages dropped, never part of one). Real TCP sockets on loopback, rospy's own
transport; no master. Needs rospy (marked `ros`)."""

from __future__ import annotations

import socket
import struct
import threading

import pytest

pytest.importorskip("rospy", reason="ROS 1's rospy is not importable here (a venv from /usr/bin/python3 "
                                    "--system-site-packages)")

from rospy.impl.tcpros_base import TCPROSTransport
from rospy.impl.tcpros_pubsub import TCPROSPub
from std_msgs.msg import String

from p3dx_hil.ros.fastpath import DirectFirstConnection

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]

PAYLOAD = 1000


def frame(i: int) -> bytes:
    """A TCPROS frame (length, then the bytes) whose payload says which message it is."""
    return struct.pack("<I", PAYLOAD) + struct.pack("<I", i) * (PAYLOAD // 4)


def read_frames(sock: socket.socket, expected_last: int) -> list[int]:
    """Parse the stream into frames until frame `expected_last`; each must be whole and self-consistent."""
    buf, out = b"", []
    while not out or out[-1] != expected_last:
        chunk = sock.recv(65536)
        assert chunk, "the stream ended before the last message"
        buf += chunk
        while len(buf) >= 4 + PAYLOAD:
            (length,) = struct.unpack_from("<I", buf)
            assert length == PAYLOAD, "a frame's length is not a frame's: the stream broke"
            body = buf[4:4 + PAYLOAD]
            (i,) = struct.unpack_from("<I", body)
            assert body == struct.pack("<I", i) * (PAYLOAD // 4), f"message {i} is not whole"
            out.append(i)
            buf = buf[4 + PAYLOAD:]
    return out


@pytest.fixture
def link():
    """(the publisher's transport on a real TCP socket, the subscriber's end), both with small buffers."""
    with socket.create_server(("127.0.0.1", 0)) as server:
        sub = socket.create_connection(server.getsockname())
        pub, _ = server.accept()
    sub.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    pub.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    # blocking, no timeout, as rospy's header exchange leaves its sockets (an accepted socket inherits the default
    # timeout, which a rospy subscriber elsewhere in this process sets to 60 s; with one, fastpath never sends direct)
    pub.setblocking(True)
    transport = TCPROSTransport(TCPROSPub("/fastpath", String), "/fastpath")
    transport.set_socket(pub, "test-subscriber")
    writes: list[int] = []
    original = transport.write_data

    def counted(data: bytes) -> None:  # rospy's blocking sendall: the writer thread's way
        writes.append(len(data))
        original(data)

    transport.write_data = counted
    yield transport, sub, writes
    transport.close()
    sub.close()


def test_a_message_the_socket_takes_goes_at_once_not_through_the_writer_thread(link):
    transport, sub, writes = link
    conn = DirectFirstConnection(transport, queue_size=10)
    assert conn.write_data(frame(1))
    assert writes == [] and transport.stat_num_msg == 1  # sent by the publisher's own thread
    assert sub.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 0  # the subscriber's choice, untouched
    assert transport.socket.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
    assert read_frames(sub, 1) == [1]


def test_a_subscriber_that_stops_reading_never_blocks_the_publisher_and_the_stream_stays_whole(link):
    transport, sub, writes = link
    conn = DirectFirstConnection(transport, queue_size=0)  # 0: no limit, as rospy's; every message must arrive
    n = 400  # 400 KB: far beyond what the two small socket buffers hold
    done = threading.Event()

    def publish() -> None:
        for i in range(n):
            conn.write_data(frame(i))
        done.set()

    threading.Thread(target=publish, daemon=True).start()
    assert done.wait(30), "publishing blocked on a subscriber that does not read"
    assert writes, "the full socket's share went to the writer thread"
    assert read_frames(sub, n - 1) == list(range(n))


def test_a_queue_limit_drops_whole_old_messages_never_part_of_one(link):
    transport, sub, _ = link
    conn = DirectFirstConnection(transport, queue_size=3)
    n = 200
    for i in range(n):
        conn.write_data(frame(i))
    got = read_frames(sub, n - 1)
    assert got == sorted(got) and got[-1] == n - 1 and len(got) < n  # in order, the last there, the oldest gone
