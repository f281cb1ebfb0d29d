"""A small robot side for the driver's tests, on the shared codec, over memory, TCP or a pty.

Just enough firmware to exercise the host: SYNC0/1/2, OPEN/CLOSE in every state (stale sessions),
CONFIG, ENABLE, VEL/RVEL kinematics, a SIP every cycle, HOSTBAUD honoured or not, and every command
recorded with the robot's receive time so tests can check order and keep-alive gaps.
"""

from __future__ import annotations

import math
import os
import select
import socket
import threading
import time
import tty
from dataclasses import dataclass, field
from typing import Callable

from drivers.clock import SimClock
from drivers.params import P3DX, SUBCLASSES
from drivers.sip import (
    Command,
    CommandPacket,
    Identity,
    PacketReader,
    ConfigPacket,
    StandardSip,
    decode_command,
    encode_config,
    encode_identity,
    encode_sip,
    frame,
)


@dataclass
class FixtureRobot:
    """Robot-side state machine; `receive` and `tick` return the bytes the robot sends back."""

    name: str = "Fixture"
    subclass: str = "p3dx"
    streaming: bool = False  # True: still open from a previous (dead) client
    answer_config: bool = True
    reset_baud: int = 2
    honour_hostbaud: bool = True  # False: after HOSTBAUD the robot is unreadable (silent) for 1.5 s
    silent: bool = False  # no replies at all (no robot on the line)
    corrupt_every: int = 0  # every n-th SIP gets a bad checksum
    burst_every: int = 0  # every n-th SIP is followed by line noise that looks like a header (FA FB F9)
    max_sips: int | None = None  # then the SIPs stop, the link staying open (a stalled robot)
    cycle_s: float = 0.1
    state: str = "nosync"  # nosync -> ready (after SYNC2) -> streaming (after OPEN)
    commands: list[tuple[float, CommandPacket]] = field(default_factory=list)
    v_mm_s: int = 0
    rvel_deg_s: int = 0
    enabled: bool = False
    x_mm: float = 1234.0  # arbitrary: the host must not treat XPOS as absolute
    y_mm: float = -321.0
    th_rad: float = 0.3
    sips_sent: int = 0
    mute_until: float = -1.0
    _reader: PacketReader = field(default_factory=PacketReader)
    _next_sip: float = 0.0
    _last_t: float | None = None

    def __post_init__(self) -> None:
        if self.streaming:
            self.state = "streaming"

    def receive(self, data: bytes, now: float) -> bytes:
        out = bytearray()
        for packet in self._reader.feed(data):
            cmd = decode_command(packet)
            self.commands.append((now, cmd))
            out += self._on_command(cmd, now)
        return b"" if self.silent else bytes(out)

    def _on_command(self, cmd: CommandPacket, now: float) -> bytes:
        c = cmd.command
        if c == Command.CLOSE and (cmd.arg is not None or self.state != "nosync"):  # ARIA's CLOSE carries 1
            self.state, self.enabled, self.v_mm_s, self.rvel_deg_s = "nosync", False, 0, 0
            return b""
        if self.state == "nosync":
            if c in (0, 1):
                return frame(c)
            if c == 2:
                self.state = "ready"
                return encode_identity(Identity(self.name, "Pioneer", self.subclass))
            return b""
        if c == Command.OPEN and self.state == "ready":
            self.state, self._next_sip = "streaming", now
        elif c == Command.CONFIG and self.answer_config:
            return encode_config(ConfigPacket(subclass=self.subclass, serial="FIX", name=self.name,
                                             reset_baud=self.reset_baud, watchdog_ms=2000,
                                             trans_vel_max=1500, rot_vel_max=100))
        elif c == Command.ENABLE:
            self.enabled = bool(cmd.int_arg())
        elif c == Command.VEL:
            self.v_mm_s = cmd.int_arg()
        elif c == Command.RVEL:
            self.rvel_deg_s = cmd.int_arg()
        elif c == Command.E_STOP:
            self.v_mm_s = self.rvel_deg_s = 0
        elif c == Command.HOSTBAUD and not self.honour_hostbaud:
            self.mute_until = now + 1.5
        return b""

    def tick(self, now: float) -> bytes:
        """Integrate the motion and send the SIPs that are due."""
        if self._last_t is not None and self.enabled:
            dt = now - self._last_t
            self.th_rad += math.radians(self.rvel_deg_s) * dt
            self.x_mm += self.v_mm_s * math.cos(self.th_rad) * dt
            self.y_mm += self.v_mm_s * math.sin(self.th_rad) * dt
        self._last_t = now
        if self.state != "streaming" or self.silent or now < self._next_sip:
            return b""
        self._next_sip = max(self._next_sip + self.cycle_s, now - self.cycle_s)
        if now < self.mute_until or (self.max_sips is not None and self.sips_sent >= self.max_sips):
            return b""
        self.sips_sent += 1
        packet = encode_sip(self.sip())
        if self.corrupt_every and self.sips_sent % self.corrupt_every == 0:
            packet = packet[:-1] + bytes(((packet[-1] + 1) & 0xFF,))
        if self.burst_every and self.sips_sent % self.burst_every == 0:
            packet += b"\xfa\xfb\xf9"
        return packet

    def sip(self) -> StandardSip:
        p = SUBCLASSES.get(self.subclass, P3DX)
        left, right = p.wheels_from_unicycle(self.v_mm_s, math.radians(self.rvel_deg_s))
        th_units = int(round(self.th_rad / p.angle_conv_rad))
        return StandardSip(
            moving=bool(self.v_mm_s or self.rvel_deg_s),
            xpos=int(round(self.x_mm / p.dist_conv_mm)) & 0xFFFF,
            ypos=int(round(self.y_mm / p.dist_conv_mm)) & 0xFFFF,
            thpos=(th_units + 2048) % 4096 - 2048,
            lvel=int(round(left)), rvel=int(round(right)),
            battery=125, flags=1 if self.enabled else 0,
            grip_state=0, anport=0, analog=0, digin=0xFF, digout=0xFF, battery_x10=125,
            charge_state=0, rotvel_x10=self.rvel_deg_s * 10,
        )

    def sent(self, command: int) -> list[CommandPacket]:
        return [c for _, c in self.commands if c.command == command]


class MemoryLink:
    """Host end of an in-memory link for lock-step tests: the robot runs on the clock's listener."""

    def __init__(self, robot: FixtureRobot, clock: SimClock, *, baudrate: int = 9600) -> None:
        self.robot, self.clock = robot, clock
        self.baudrate = baudrate
        self.timeout = 0.0
        self.is_open = True
        self._to_host = bytearray()
        self._to_robot = bytearray()
        self.writes: list[bytes] = []
        self.read_error: BaseException | None = None
        clock.add_listener(self._step)

    def _step(self, now: float) -> None:
        data, self._to_robot = bytes(self._to_robot), bytearray()
        self._to_host += self.robot.receive(data, now) + self.robot.tick(now)

    @property
    def in_waiting(self) -> int:
        return len(self._to_host)

    def read(self, size: int = 1) -> bytes:
        if self.read_error is not None:
            raise self.read_error
        data = bytes(self._to_host[:size])
        del self._to_host[:size]
        return data

    def write(self, data: bytes) -> int:
        self.writes.append(bytes(data))
        self._to_robot += data
        return len(data)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.is_open = False
        self.clock.remove_listener(self._step)

    def opener(self, url: str, **_: object) -> "MemoryLink":
        return self


class _Served:
    """A robot served on a background thread in real time (for threaded, wall-clock tests)."""

    url: str

    def __init__(self, robot: FixtureRobot) -> None:
        self.robot = robot
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)

    def __enter__(self) -> "_Served":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._cleanup()

    def _pump(self, fd_read: Callable[[], bytes | None], fd_write: Callable[[bytes], None], wait_fd: object) -> bool:
        """One step: read what came, answer, send due SIPs; False when the peer hung up."""
        ready, _, _ = select.select([wait_fd], [], [], 0.01)
        now = time.monotonic()
        out = b""
        if ready:
            data = fd_read()
            if data is None:
                return False
            out += self.robot.receive(data, now)
        out += self.robot.tick(now)
        if out:
            fd_write(out)
        return True

    def _serve(self) -> None:
        raise NotImplementedError

    def _cleanup(self) -> None:
        pass


class TcpFixture(_Served):
    """The fixture robot on 127.0.0.1, port 0 (one client at a time, like MobileSim)."""

    def __init__(self, robot: FixtureRobot) -> None:
        super().__init__(robot)
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self.url = f"socket://127.0.0.1:{self.port}"

    def _serve(self) -> None:
        self._listener.settimeout(0.02)
        while not self._stop.is_set():
            self.robot.tick(time.monotonic())
            try:
                conn, _ = self._listener.accept()
            except socket.timeout:
                continue
            with conn:
                def recv() -> bytes | None:
                    try:
                        return conn.recv(4096) or None
                    except OSError:
                        return None

                def send(data: bytes) -> None:
                    try:
                        conn.sendall(data)
                    except OSError:
                        pass

                while not self._stop.is_set() and self._pump(recv, send, conn):
                    pass

    def _cleanup(self) -> None:
        self._listener.close()


class PtyFixture(_Served):
    """The fixture robot behind a pty; `path` is the device the host opens."""

    def __init__(self, robot: FixtureRobot) -> None:
        super().__init__(robot)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.path = self.url = os.ttyname(self._slave)

    def _serve(self) -> None:
        def recv() -> bytes | None:
            try:
                return os.read(self._master, 4096)
            except BlockingIOError:
                return b""
            except OSError:
                return b""  # EIO while no one has the slave open: keep serving

        def send(data: bytes) -> None:
            try:
                os.write(self._master, data)
            except OSError:
                pass  # buffer full while nobody reads: a real serial line drops bytes too

        while not self._stop.is_set():
            self._pump(recv, send, self._master)

    def _cleanup(self) -> None:
        os.close(self._master)
        os.close(self._slave)
