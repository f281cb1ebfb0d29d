"""TCP transport: one listening port per robot, one client at a time (MobileSim's 8101, 8102, ...).

A second client while one is connected (or while a disconnect fault holds the link down) is accepted
and closed at once, so it sees EOF immediately instead of hanging in the backlog. CLOSE from the host,
or a disconnect fault, closes the client's socket; the robot then waits for the next client, unless
the `one_client` fault plays AMRISim as shipped: its port stays bound but is never accepted from
again, so a later client connects and hears nothing.

The sockets have no threads of their own: they are watched by the wall ticker of the robot's clock
(`mock_robot.timer`), which accepts, reads and drains them between the robots' SIPs, so a process of a
hundred robots has one thread that never waits for another to get its SIPs out (a polling thread per
socket cost the ticker its GIL and a fifth of a core at 100 robots).
"""

from __future__ import annotations

import errno
import selectors
import socket
import threading
from collections.abc import Iterable, Sequence

from drivers.errors import LinkError
from mock_robot.firmware import Firmware
from mock_robot.link import FaultyLink
from mock_robot.timer import WallTicker, ticker_of

# Sends never block: the firmware sends from the ticker all robots share, so a client that stops reading
# must not stall the others. Each client has an outbox of at most OUTBOX_LIMIT bytes that the ticker drains
# as the socket takes them; a packet that does not fit is lost whole and counted (`packets_lost`), as bytes
# are lost when a real UART overruns, but the stream stays framed.
OUTBOX_LIMIT = 64 * 1024  # bytes queued for a client that does not read (~10 s of SIPs with sonar)
STOP_WAIT_S = 2.0  # how long `stop` waits for the ticker to let go of the sockets
READ, WRITE = selectors.EVENT_READ, selectors.EVENT_WRITE


def listen(host: str, port: int, what: str = "robot") -> socket.socket:
    """A listening socket, or one clear LinkError line (port in use, bad address)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
        sock.listen(4)
    except OSError as exc:
        sock.close()
        why = "port in use" if exc.errno == errno.EADDRINUSE else exc.strerror or str(exc)
        raise LinkError(f"cannot listen for {what} on {host}:{port}: {why}") from None
    return sock


class TcpRobotServer:
    """Serves one `Firmware` on a TCP port; `port` 0 picks a free one (read it back from `.port`).

    Everything but `start`, `stop` and `hang_up` runs on the ticker's thread."""

    def __init__(self, firmware: Firmware, host: str = "127.0.0.1", port: int = 0) -> None:
        self.firmware = firmware
        self.link = FaultyLink(firmware)
        self.host = host
        self._requested_port = port
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._lock = threading.Lock()
        self._loop: WallTicker = ticker_of(firmware.clock)
        self._sealed = False  # one_client: the first client has gone, nobody is accepted again
        self.clients_served = 0
        self.clients_refused = 0
        self.packets_lost = 0  # packets that did not fit a slow client's outbox
        self._hung_up = False  # the current client's socket was shut down; the ticker ends it next
        self._outbox = bytearray()
        self._out_lock = threading.Lock()
        self._writing = False  # the ticker watches the client for room (or has been asked to)

    @property
    def port(self) -> int:
        if self._listener is None:
            raise LinkError("the robot server is not started")
        return int(self._listener.getsockname()[1])

    @property
    def url(self) -> str:
        """The pyserial URL a host opens: socket://HOST:PORT."""
        return f"socket://{self.host}:{self.port}"

    def start(self) -> TcpRobotServer:
        self._listener = listener = listen(self.host, self._requested_port, self.firmware.settings.name)
        listener.setblocking(False)
        self._sealed = False
        self._loop.post(lambda: self._loop.watch(listener, READ, self._on_listener))
        self.link.start()
        return self

    def stop(self) -> None:
        listener = self._listener
        if listener is None:
            return
        self.hang_up()
        done = threading.Event()

        def let_go() -> None:
            if self._client is not None:
                self._end_client(self._client)
            self._loop.unwatch(listener)
            done.set()

        if self._loop.on_thread():
            let_go()
        else:
            self._loop.post(let_go)
            done.wait(STOP_WAIT_S)
        listener.close()
        self.link.stop()

    def __enter__(self) -> TcpRobotServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def hang_up(self) -> None:
        """Close the current client's socket (CLOSE, a disconnect fault, or stop); any thread."""
        with self._lock:
            client = self._client
            self._hung_up = client is not None
        if client is not None:
            try:
                client.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def _on_listener(self, mask: int) -> None:
        listener = self._listener
        assert listener is not None
        if self._client is not None and self._hung_up:  # hung up, its EOF not read yet: not a second client
            self._end_client(self._client)
        if self._sealed:
            return
        try:
            conn, _ = listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # closed under us (stop)
            self._loop.unwatch(listener)
            return
        with self._lock:
            busy = self._client is not None or not self.link.up
            if not busy:
                self._client, self._hung_up = conn, False
        if busy:
            self.clients_refused += 1
            conn.close()
            return
        self.clients_served += 1
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        with self._out_lock:
            self._outbox.clear()
            self._writing = False
        self._loop.watch(conn, READ, lambda events: self._on_client(conn, events))
        self.link.attach(lambda data: self._send(conn, data), self.hang_up)

    def _on_client(self, conn: socket.socket, mask: int) -> None:
        """What the client's socket is ready for: drain the outbox, read; the client ended once it has gone."""
        if mask & WRITE:
            self._flush(conn)
            self._watch_room(conn)
        if not mask & READ:
            return
        try:
            data = conn.recv(4096)
        except BlockingIOError:
            return
        except (OSError, ValueError):
            data = b""
        if data:
            self.link.receive(data)
        elif self._client is conn:
            self._end_client(conn)

    def _end_client(self, conn: socket.socket) -> None:
        self._loop.unwatch(conn)
        self.link.detach()
        self.link.link_closed()
        with self._lock:
            self._client = None
        conn.close()
        self._sealed = self.link.one_client  # AMRISim: its ArSocket never really closes
        if self._sealed and self._listener is not None:
            self._loop.unwatch(self._listener)

    def _watch_room(self, conn: socket.socket) -> None:
        """On the ticker: watch for room to write while the outbox holds bytes, and only then."""
        with self._out_lock:
            self._writing = bool(self._outbox)
            events = READ | (WRITE if self._writing else 0)
        if self._client is conn:
            self._loop.modify(conn, events, lambda mask: self._on_client(conn, mask))

    def _send(self, conn: socket.socket, data: bytes) -> None:
        """Queue one whole packet and send what the socket takes now; never blocks (see the module doc)."""
        with self._out_lock:
            if len(self._outbox) + len(data) > OUTBOX_LIMIT:
                self.packets_lost += 1
                return
            self._outbox += data  # one packet, whole (ARIA drops packets split by >100 ms)
        self._flush(conn)
        with self._out_lock:
            waiting = bool(self._outbox) and not self._writing
            self._writing = self._writing or waiting
        if waiting:  # the socket is full: drained as it takes more
            self._loop.post(lambda: self._watch_room(conn))

    def _flush(self, conn: socket.socket) -> None:
        with self._out_lock:
            try:
                sent = conn.send(self._outbox) if self._outbox else 0
            except BlockingIOError:
                return
            except OSError:
                self._outbox.clear()
                sent = -1
            else:
                del self._outbox[:sent]
        if sent < 0:
            self.hang_up()


class Fleet:
    """N robots on consecutive ports from `port` (0: each picks a free one), started together."""

    def __init__(self, firmwares: Sequence[Firmware], host: str = "127.0.0.1", port: int = 0) -> None:
        self.servers = [TcpRobotServer(fw, host, port + i if port else 0) for i, fw in enumerate(firmwares)]

    @property
    def firmwares(self) -> list[Firmware]:
        return [s.firmware for s in self.servers]

    @property
    def urls(self) -> list[str]:
        return [s.url for s in self.servers]

    @property
    def ports(self) -> list[int]:
        return [s.port for s in self.servers]

    def start(self) -> Fleet:
        started: list[TcpRobotServer] = []
        try:
            for server in self.servers:
                started.append(server.start())
        except LinkError:
            _stop_all(started)
            raise
        return self

    def stop(self) -> None:
        _stop_all(self.servers)

    def __enter__(self) -> Fleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _stop_all(servers: Iterable[TcpRobotServer]) -> None:
    for server in servers:
        if server._listener is not None:
            server.stop()
