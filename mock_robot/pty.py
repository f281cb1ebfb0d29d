"""Pty transport: the robot behind a pseudo-terminal, as if on a serial cable (`.path` is the device).

The slave side is put in raw mode and kept open by us, so the line survives clients coming and going
and a new client may find a stale SIP stream (pyserial flushes input on open; ARIA copes: its connect
skips what it does not expect).
Writes never block: when nobody reads and the line's buffer is full, bytes are lost, as on a real
serial port.

The line has a baud rate, as a cable has: the rate the host set on the pty (its termios speed) must
match the firmware's `line_baud` (FLASH `serial_baud`, or what HOSTBAUD switched it to for the
session), or every byte either way arrives as noise, the way a UART mis-samples a wrong-rate frame.

And the line takes time (`paced`, the default): a byte is 10 bits (8N1), so bytes cross no faster
than baud/10 a second, one after another. A SIP of 89 bytes (16 sonar readings) takes 93 ms at 9600
baud and 23 ms at 38400: at 9600 a sonar SIP stream keeps the line 93 % busy. The robot's bytes are
sent at its rate when it writes them and heard as noise if the host's rate differs when they arrive;
the host's bytes are taken at the host's rate when the read loop sees them (so a host that waits a
moment after writing before it changes its rate, as ARIA and this driver do after HOSTBAUD, is
judged at the rate it wrote at) and reach the firmware after their wire time. On a `SimClock` the
wire runs in simulated time (a clock listener delivers what is due); on the wall clock a thread
delivers it, in slices of at least `SLICE_S` as a USB-serial adapter's latency timer does.
"""

from __future__ import annotations

import math
import os
import select
import termios
import threading
import tty
from collections import deque

from drivers.sip import BAUD_CODES
from mock_robot.firmware import Firmware
from mock_robot.link import FaultyLink

# termios speed constants of the P3-DX's host rates
_SPEEDS = {getattr(termios, f"B{baud}"): baud for baud in BAUD_CODES}
BITS_PER_BYTE = 10  # start bit, 8 data bits, stop bit
SLICE_S = 0.005  # the wall-clock wire delivers at most every 5 ms (FTDI latency timers: 1-16 ms)


def _noise(data: bytes) -> bytes:
    """What a wrong-rate UART makes of `data`: as many bytes, none of them a packet header (0xFA)."""
    return bytes(b & 0x0F for b in data)


def byte_time(baud: int) -> float:
    """Seconds one byte occupies the line."""
    return BITS_PER_BYTE / baud


class Wire:
    """One direction of a serial line: chunks queue up and cross byte by byte at their rate."""

    def __init__(self) -> None:
        self._chunks: deque[list] = deque()  # [start s, byte time s, rate, data, bytes delivered]
        self.free_at = -math.inf  # when the last byte queued will have crossed

    def put(self, now: float, data: bytes, baud: int) -> None:
        start, bt = max(now, self.free_at), byte_time(baud)
        self._chunks.append([start, bt, baud, data, 0])
        self.free_at = start + len(data) * bt

    @property
    def next_due(self) -> float:
        """When the next byte will have crossed (inf: nothing on the line)."""
        if not self._chunks:
            return math.inf
        start, bt, _, _, done = self._chunks[0]
        return start + (done + 1) * bt

    def take(self, now: float) -> list[tuple[int, bytes]]:
        """(rate, bytes) that have crossed by `now`, in order."""
        out: list[tuple[int, bytes]] = []
        while self._chunks:
            chunk = self._chunks[0]
            start, bt, baud, data, done = chunk
            crossed = min(len(data), int((now - start) / bt + 1e-9))
            if crossed > done:
                out.append((baud, data[done:crossed]))
                chunk[4] = crossed
            if crossed < len(data):
                break
            self._chunks.popleft()
        return out

    def clear(self) -> None:
        self._chunks.clear()
        self.free_at = -math.inf


class PtyRobot:
    """Serves one `Firmware` on a fresh pty. `paced=False`: bytes cross at once (rates still must match)."""

    def __init__(self, firmware: Firmware, *, paced: bool = True, log_limit: int = 10_000) -> None:
        self.firmware = firmware
        self.link = FaultyLink(firmware)
        self.paced = paced
        self._master = self._slave = -1
        self.path = ""
        self._running = False
        self._threads: list[threading.Thread] = []
        self.bytes_lost = 0
        self._cond = threading.Condition()
        self._tx, self._rx = Wire(), Wire()
        self.delivered: deque[tuple[float, bytes]] = deque(maxlen=log_limit)  # (clock time, bytes) to the host
        self._simulated = bool(getattr(firmware.clock, "simulated", False))

    def start(self) -> PtyRobot:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._running = True
        self.link.attach(self._write)
        name = f"p3dx-mock-{self.firmware.settings.name}-pty"
        self._threads = [threading.Thread(target=self._read_loop, daemon=True, name=name)]
        if self.paced and not self._simulated:
            self._threads.append(threading.Thread(target=self._pace_loop, daemon=True, name=name + "-wire"))
        for thread in self._threads:
            thread.start()
        self.link.start()
        if self.paced and self._simulated:
            self.firmware.clock.add_listener(self._deliver)  # type: ignore[attr-defined]  # after the firmware's
        return self

    def stop(self) -> None:
        with self._cond:
            self._running = False
            self._cond.notify_all()
        for thread in self._threads:
            thread.join(timeout=2.0)
        if self.paced and self._simulated:
            self.firmware.clock.remove_listener(self._deliver)  # type: ignore[attr-defined]
        self.link.stop()
        self.link.detach()
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    def __enter__(self) -> PtyRobot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def host_baud(self) -> int | None:
        """The rate the host has set on its end of the line (None: one the P3-DX does not talk)."""
        try:
            return _SPEEDS.get(termios.tcgetattr(self._slave)[5])
        except termios.error:
            return None

    # --- robot -> host ----------------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        if not self.paced:
            self._to_host(self.firmware.line_baud, data)
            return
        with self._cond:
            self._tx.put(self.firmware.clock.now(), data, self.firmware.line_baud)
            self._cond.notify()

    def _to_host(self, baud: int, data: bytes) -> None:
        if self.host_baud() != baud:
            data = _noise(data)
        try:
            written = os.write(self._master, data)
        except (BlockingIOError, OSError):
            written = 0
        self.bytes_lost += len(data) - written
        if written:
            self.delivered.append((self.firmware.clock.now(), data[:written]))

    # --- host -> robot ----------------------------------------------------------------------

    def _read_loop(self) -> None:
        while self._running:
            ready, _, _ = select.select([self._master], [], [], 0.1)
            if not ready:
                continue
            baud = self.host_baud()  # at once: the host may change its rate right after writing
            try:
                data = os.read(self._master, 4096)
            except (BlockingIOError, OSError):
                continue
            if not data:
                continue
            if self.paced:
                with self._cond:
                    self._rx.put(self.firmware.clock.now(), data, baud or self.firmware.line_baud)
                    self._cond.notify()
            else:
                self._to_firmware(baud, data)

    def _to_firmware(self, baud: int | None, data: bytes) -> None:
        self.link.receive(data if baud == self.firmware.line_baud else _noise(data))

    # --- the wire ---------------------------------------------------------------------------

    def _deliver(self, now: float) -> None:
        """Hand over what has crossed by `now` (never under our lock while in the firmware's)."""
        with self._cond:
            tx, rx = self._tx.take(now), self._rx.take(now)
        for baud, data in rx:
            self._to_firmware(baud, data)
        for baud, data in tx:
            self._to_host(baud, data)

    def _pace_loop(self) -> None:
        clock = self.firmware.clock
        last = -math.inf
        while True:
            with self._cond:
                while self._running:
                    due = max(min(self._tx.next_due, self._rx.next_due), last + SLICE_S)
                    wait = due - clock.now()
                    if wait <= 0:
                        break
                    self._cond.wait(None if math.isinf(wait) else wait)
                if not self._running:
                    return
            last = clock.now()
            self._deliver(last)
