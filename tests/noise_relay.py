"""A noisy serial line between a host and a pty robot (`mock_robot.pty.PtyRobot`, `p3dx-mock --pty`).

The relay opens the robot's pty as a cable's far end would and offers a fresh pty (`path`) to the host;
a thread copies the bytes both ways and, per byte and at `rate`, flips a bit, drops it or inserts a
random byte after it, from one seeded generator, so a noisy run replays. The host's line speed (its
termios rate) is set on the robot's pty as it changes, so a HOSTBAUD switch crosses the relay.
`lose` removes exact packets from the host's stream (the first `times` of each), for a test that
must lose one command.
"""

from __future__ import annotations

import os
import random
import select
import termios
import threading
import tty


class NoiseRelay:
    def __init__(self, robot_path: str, rate: float = 0.0, seed: int = 0,
                 lose: dict[bytes, int] | None = None) -> None:
        self.robot_path, self.rate = robot_path, rate
        self.lose = dict(lose or {})  # host->robot packet bytes -> how many more of them to drop
        self.lost: list[bytes] = []
        self.mangled = 0  # bytes flipped, dropped or inserted
        self._rng = random.Random(seed)
        self._running = False
        self._thread: threading.Thread | None = None
        self.path = ""

    def start(self) -> NoiseRelay:
        self._robot = os.open(self.robot_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self._robot)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self._running = True
        self._thread = threading.Thread(target=self._loop, daemon=True, name="noise-relay")
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave, self._robot):
            os.close(fd)

    def __enter__(self) -> NoiseRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _mangle(self, data: bytes) -> bytes:
        if not self.rate:
            return data
        out = bytearray()
        for b in data:
            if self._rng.random() >= self.rate:
                out.append(b)
                continue
            self.mangled += 1
            kind = self._rng.randrange(3)
            if kind == 0:
                out.append(b ^ (1 << self._rng.randrange(8)))  # a flipped bit
            elif kind == 2:
                out += bytes((b, self._rng.randrange(256)))  # a byte inserted after it
            # kind 1: dropped
        return bytes(out)

    def _from_host(self, data: bytes) -> bytes:
        for packet, times in self.lose.items():
            while times and packet in data:
                data = data.replace(packet, b"", 1)
                self.lost.append(packet)
                times -= 1
            self.lose[packet] = times
        return self._mangle(data)

    def _sync_speed(self) -> None:
        """The robot's end runs at the rate the host set on its end (a cable has one rate)."""
        host, robot = termios.tcgetattr(self._slave), termios.tcgetattr(self._robot)
        if host[4:6] != robot[4:6]:
            robot[4:6] = host[4:6]
            termios.tcsetattr(self._robot, termios.TCSANOW, robot)

    def _loop(self) -> None:
        while self._running:
            self._sync_speed()
            ready, _, _ = select.select([self._master, self._robot], [], [], 0.005)
            for src, dst, through in ((self._master, self._robot, self._from_host),
                                      (self._robot, self._master, self._mangle)):
                if src not in ready:
                    continue
                try:
                    data = os.read(src, 4096)
                except (BlockingIOError, OSError):
                    continue
                self._sync_speed()  # before the bytes go on: the host may switch right after writing
                try:
                    os.write(dst, through(data))
                except (BlockingIOError, OSError):
                    pass  # a full line loses bytes, as a serial port does
