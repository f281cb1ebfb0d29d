"""TCP transport: one listening port per robot, one client at a time (MobileSim's 8101, 8102, ...).

A second client while one is connected (or while a disconnect fault holds the link down) is accepted
and closed at once, so it sees EOF immediately instead of hanging in the backlog. CLOSE from the host,
or a disconnect fault, closes the client's socket; the robot then waits for the next client, unless
the `one_client` fault plays AMRISim as shipped: its port stays bound but is never accepted from
again, so a later client connects and hears nothing.
"""

from __future__ import annotations

import errno
import select
import socket
import threading
import time
from collections.abc import Iterable, Sequence

from drivers.errors import LinkError
from mock_robot.firmware import Firmware
from mock_robot.link import FaultyLink

# Sends never block: the firmware sends under its lock, from the one ticker thread all robots share, so
# a client that stops reading must not stall the others. Each client has an outbox of at most
# OUTBOX_LIMIT bytes that its serving thread drains as the socket takes them; a packet that does not fit
# is lost whole and counted (`packets_lost`), as bytes are lost when a real UART overruns, but the stream
# stays framed.
OUTBOX_LIMIT = 64 * 1024  # bytes queued for a client that does not read (~10 s of SIPs with sonar)
POLL_S = 0.02  # how often a serving thread looks whether its client's socket takes queued bytes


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
    """Serves one `Firmware` on a TCP port; `port` 0 picks a free one (read it back from `.port`)."""

    def __init__(self, firmware: Firmware, host: str = "127.0.0.1", port: int = 0) -> None:
        self.firmware = firmware
        self.link = FaultyLink(firmware)
        self.host = host
        self._requested_port = port
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._lock = threading.Lock()
        self._threads: list[threading.Thread] = []
        self._running = False
        self._sealed = False  # one_client: the first client has gone, nobody is accepted again
        self.clients_served = 0
        self.clients_refused = 0
        self.packets_lost = 0  # packets that did not fit a slow client's outbox
        self._hung_up = False  # the current client's socket was shut down; its thread is finishing
        self._free = threading.Event()  # no client (set by a serving thread when it is done)
        self._free.set()
        self._outbox = bytearray()
        self._out_lock = threading.Lock()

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
        self._listener = listen(self.host, self._requested_port, self.firmware.settings.name)
        self._listener.settimeout(0.1)
        self._running = True
        self._spawn(self._accept_loop, "accept")
        self.link.start()
        return self

    def stop(self) -> None:
        self._running = False
        self.hang_up()
        for t in self._threads:
            if t is not threading.current_thread():
                t.join(timeout=2.0)
        self._threads.clear()
        if self._listener is not None:
            self._listener.close()
        self.link.stop()

    def __enter__(self) -> TcpRobotServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def hang_up(self) -> None:
        """Close the current client's socket (CLOSE, a disconnect fault, or stop)."""
        with self._lock:
            client = self._client
            self._hung_up = client is not None
        if client is not None:
            try:
                client.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def _spawn(self, target, what: str, *args: object) -> None:
        t = threading.Thread(target=target, args=args, daemon=True,
                             name=f"p3dx-mock-{self.firmware.settings.name}-{what}")
        self._threads = [x for x in self._threads if x.is_alive()]
        self._threads.append(t)
        t.start()

    def _accept_loop(self) -> None:
        assert self._listener is not None
        while self._running:
            if self._sealed:
                time.sleep(0.1)
                continue
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                finishing = self._client is not None and self._hung_up
            if finishing:  # the last client was hung up: its thread is about to let go; not a second client
                self._free.wait(1.0)
            with self._lock:
                busy = self._client is not None or not self.link.up
                if not busy:
                    self._client, self._hung_up = conn, False
                    self._free.clear()
            if busy:
                self.clients_refused += 1
                conn.close()
                continue
            self.clients_served += 1
            self._spawn(self._serve, "client", conn)

    def _serve(self, conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        with self._out_lock:
            self._outbox.clear()
        self.link.attach(lambda data: self._send(conn, data), self.hang_up)
        try:
            while self._running:
                with self._out_lock:
                    pending = bool(self._outbox)
                try:
                    readable, writable, _ = select.select([conn], [conn] if pending else [], [], POLL_S)
                    if writable:
                        self._flush(conn)
                    if not readable:
                        continue
                    data = conn.recv(4096)
                except BlockingIOError:
                    continue
                except (OSError, ValueError):
                    break
                if not data:
                    break
                self.link.receive(data)
        finally:
            self.link.detach()
            self.link.link_closed()
            with self._lock:
                self._client = None
                self._free.set()
            conn.close()
            self._sealed = self.link.one_client  # AMRISim: its ArSocket never really closes

    def _send(self, conn: socket.socket, data: bytes) -> None:
        """Queue one whole packet and send what the socket takes now; never blocks (see the module doc)."""
        with self._out_lock:
            if len(self._outbox) + len(data) > OUTBOX_LIMIT:
                self.packets_lost += 1
                return
            self._outbox += data  # one packet, whole (ARIA drops packets split by >100 ms)
        self._flush(conn)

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
