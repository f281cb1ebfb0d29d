"""Pty transport: the robot behind a pseudo-terminal, as if on a serial cable (`.path` is the device).

The slave side is put in raw mode and kept open by us, so the line survives clients coming and going
and a new client may find a stale SIP stream (pyserial flushes input on open; ARIA copes, §2.3).
Baud rates and HOSTBAUD mean nothing on a pty: they are only recorded. Writes never block: when
nobody reads and the line's buffer is full, bytes are lost, as on a real serial port.
"""

from __future__ import annotations

import os
import select
import threading
import tty

from mock_robot.firmware import Firmware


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

    def _write(self, data: bytes) -> None:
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
            try:
                data = os.read(self._master, 4096)
            except (BlockingIOError, OSError):
                continue
            if data:
                self.firmware.receive(data)
