"""Pty transport: the robot behind a pseudo-terminal, as if on a serial cable (`.path` is the device).

The slave side is put in raw mode and kept open by us, so the line survives clients coming and going
and a new client may find a stale SIP stream (pyserial flushes input on open; ARIA copes, §2.3).
Writes never block: when nobody reads and the line's buffer is full, bytes are lost, as on a real
serial port.

The line has a baud rate, as a cable has: the rate the host set on the pty (its termios speed) must
match the firmware's `line_baud` (FLASH `serial_baud`, or what HOSTBAUD switched it to for the
session), or every byte either way arrives as noise, the way a UART mis-samples a wrong-rate frame.
A pty cannot tell at which rate a byte was written, only the rate the host has when it is read; the
read loop looks the moment bytes arrive, so a host that waits a moment after writing before it
changes its rate (as ARIA and this driver do after HOSTBAUD) is judged at the rate it wrote at.
"""

from __future__ import annotations

import os
import select
import termios
import threading
import tty

from drivers.sip import BAUD_CODES
from mock_robot.firmware import Firmware

# termios speed constants of the P3-DX's host rates
_SPEEDS = {getattr(termios, f"B{baud}"): baud for baud in BAUD_CODES}


def _noise(data: bytes) -> bytes:
    """What a wrong-rate UART makes of `data`: as many bytes, none of them a packet header (0xFA)."""
    return bytes(b & 0x0F for b in data)


class PtyRobot:
    """Serves one `Firmware` on a fresh pty."""

    def __init__(self, firmware: Firmware) -> None:
        self.firmware = firmware
        self._master = self._slave = -1
        self.path = ""
        self._running = False
        self._thread: threading.Thread | None = None
        self.bytes_lost = 0

    def start(self) -> "PtyRobot":
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._running = True
        self.firmware.attach(self._write)
        self._thread = threading.Thread(target=self._read_loop, daemon=True,
                                        name=f"p3dx-mock-{self.firmware.settings.name}-pty")
        self._thread.start()
        self.firmware.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.firmware.stop()
        self.firmware.detach()
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    def __enter__(self) -> "PtyRobot":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def host_baud(self) -> int | None:
        """The rate the host has set on its end of the line (None: one the P3-DX does not talk)."""
        try:
            return _SPEEDS.get(termios.tcgetattr(self._slave)[5])
        except termios.error:
            return None

    def _in_tune(self) -> bool:
        return self.host_baud() == self.firmware.line_baud

    def _write(self, data: bytes) -> None:
        if not self._in_tune():
            data = _noise(data)
        try:
            written = os.write(self._master, data)
        except (BlockingIOError, OSError):
            written = 0
        self.bytes_lost += len(data) - written

    def _read_loop(self) -> None:
        while self._running:
            ready, _, _ = select.select([self._master], [], [], 0.1)
            if not ready:
                continue
            in_tune = self._in_tune()  # at once: the host may change its rate right after writing
            try:
                data = os.read(self._master, 4096)
            except (BlockingIOError, OSError):
                continue
            if data:
                self.firmware.receive(data if in_tune else _noise(data))
