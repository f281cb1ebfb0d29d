"""The link's faults, as a wrapper at the transport's edge (as pyserial's `spy://` wraps a port).

A transport talks to a `FaultyLink` exactly as it would to the firmware behind it (`receive`, `attach`,
`start`, ...). The link drops and corrupts bytes, delays them, and goes down and up as the firmware's
`Faults` plan says; the firmware never sees a link fault, only the bytes that got through. With a
perfect link every call passes straight through.

Everything random draws from one seeded Generator, so a faulty run replays exactly.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable

import numpy as np

from drivers.clock import Clock
from mock_robot.firmware import Firmware, Send
from mock_robot.settings import RobotSettings
from mock_robot.timer import attach, detach


class DelayLine:
    """Chunks of bytes held until their due time (added latency)."""

    def __init__(self) -> None:
        self._items: deque[tuple[float, bytes]] = deque()

    def put(self, due: float, data: bytes) -> None:
        self._items.append((due, data))

    def take_due(self, now: float) -> list[bytes]:
        out = []
        while self._items and self._items[0][0] <= now:
            out.append(self._items.popleft()[1])
        return out

    @property
    def next_due(self) -> float:
        return self._items[0][0] if self._items else math.inf


class FaultyLink:
    """The line between a transport and `firmware`, with the link faults of `firmware.faults`.

    Thread-safe. Its own lock is never held while calling the firmware or the transport, so the
    firmware may send into it under the firmware's lock.
    """

    def __init__(self, firmware: Firmware) -> None:
        self.firmware = firmware
        self.faults = firmware.faults
        self.clock: Clock = firmware.clock
        seed = self.faults.seed
        self.rng = np.random.default_rng(seed if seed is not None else firmware.link_seed)
        self.bytes_dropped = 0
        self.bytes_corrupted = 0
        self.on_deadline: Callable[[FaultyLink, float], None] | None = None  # set by a wall ticker
        self._lock = threading.Lock()
        self._send: Send | None = None
        self._hang_up: Callable[[], None] | None = None
        self._to_host, self._to_robot = DelayLine(), DelayLine()
        self._went_down = False
        self._started = False

    @property
    def settings(self) -> RobotSettings:
        return self.firmware.settings

    @property
    def one_client(self) -> bool:
        return self.faults.one_client

    @property
    def up(self) -> bool:
        return not self.faults.link_down(self.clock.now() - self.firmware.t0)

    # --- what a transport calls, as on the firmware -------------------------------------------------

    def attach(self, send: Send, hang_up: Callable[[], None] | None = None) -> None:
        with self._lock:
            self._send, self._hang_up = send, hang_up
        self.firmware.attach(self._from_robot, hang_up)  # CLOSE hangs up the transport itself

    def detach(self) -> None:
        with self._lock:
            self._send = self._hang_up = None
        self.firmware.detach()

    @property
    def attached(self) -> bool:
        return self.firmware.attached

    def link_closed(self) -> None:
        self.firmware.link_closed()

    def start(self) -> None:
        self.firmware.start()
        with self._lock:
            starting, self._started = not self._started, True
        if starting:
            attach(self)

    def stop(self) -> None:
        with self._lock:
            stopping, self._started = self._started, False
        if stopping:
            detach(self)
        self.firmware.stop()

    def receive(self, data: bytes) -> None:
        """Bytes from the host, as far as they get."""
        data = self._pass(data, self.faults.rx_drop_rate, self.faults.rx_corrupt_rate, self._to_robot)
        if data:
            self.firmware.receive(data)

    def _from_robot(self, packet: bytes) -> None:
        data = self._pass(packet, self.faults.drop_rate, self.faults.corrupt_rate, self._to_host)
        send = self._send
        if data and send is not None:
            send(data)

    def _pass(self, data: bytes, drop: float, corrupt: float, line: DelayLine) -> bytes:
        """What of `data` crosses now: nothing while the link is down, the rest mangled; delayed
        bytes go on `line` (and b"" is returned)."""
        now = self.clock.now()
        self._events(now)
        if not self.up:
            return b""
        data = self._mangle(data, drop, corrupt)
        if self.faults.latency_s <= 0 or not data:
            return data
        due = now + self.faults.latency_s
        with self._lock:
            line.put(due, data)
        if self.on_deadline is not None:
            self.on_deadline(self, due)
        return b""

    def _mangle(self, data: bytes, drop: float, corrupt: float) -> bytes:
        if not (drop or corrupt) or not data:
            return data
        with self._lock:
            buf = np.frombuffer(data, dtype=np.uint8).copy()
            if corrupt:
                hit = self.rng.random(buf.size) < corrupt
                buf[hit] ^= self.rng.integers(1, 256, int(hit.sum()), dtype=np.uint8)
                self.bytes_corrupted += int(hit.sum())
            if drop:
                keep = self.rng.random(buf.size) >= drop
                self.bytes_dropped += int(buf.size - keep.sum())
                buf = buf[keep]
        return buf.tobytes()

    def _events(self, now: float) -> None:
        """The link going down hangs up the transport's client (once: a TCP socket is closed)."""
        if self._went_down or not self.faults.link_down(now - self.firmware.t0):
            return
        with self._lock:
            hang_up, self._went_down = self._hang_up, True
        if hang_up is not None:
            hang_up()

    # --- time (a clock listener, or the wall ticker's) --------------------------------------------

    def next_deadline(self) -> float:
        """The next clock time at which `tick` has something to do (delayed bytes, the link going down or up)."""
        t0 = self.firmware.t0
        return min(self._to_host.next_due, self._to_robot.next_due,
                   t0 + self.faults.next_link_event(self.clock.now() - t0))

    def tick(self, now: float, wait: bool = True) -> float:
        """Deliver what is due by `now`, both ways; returns the next deadline."""
        self._events(now)
        with self._lock:
            inbound, outbound, send = self._to_robot.take_due(now), self._to_host.take_due(now), self._send
        for data in inbound:
            self.firmware.receive(data)
        for data in outbound:
            if send is not None:
                send(data)
        with self._lock:
            return self.next_deadline()
