"""Helpers for tests that talk to an emulated robot as a host would, with raw bytes (imported as `wire`: pytest
puts this folder on the path; benchmarks/signal_soak.py puts it there itself).

`ARIA_SYNC`, `ARIA_OPEN`, ... are ARIA's connect sequence as captured on the wire (recorded from an unmodified
ARIA client); `Recorder` collects what a firmware sends, decoded by the shared codec; `sim_robot` puts one behind
its link on a `SimClock`; `from_the_stop` and `motion_after_the_stop` judge a command log against the host's stop.
The rest is what only tests need of the codec and the emulator: VEL2's host side (the driver never sends it),
the encoder packet decoded by hand (the driver never reads it), a pty line's queue, an embedded robot's odometry
in the run's frame.
"""

from __future__ import annotations

import math
import struct
import threading
from dataclasses import dataclass

from drivers.clock import SimClock
from drivers.sip import Command, EncoderCounts, Packet, PacketReader, encode_command
from mock_robot.faults import Faults
from mock_robot.firmware import Firmware
from mock_robot.link import FaultyLink
from mock_robot.pty import PtyRobot
from mock_robot.settings import RobotSettings
from p3dx_hil.compose.embedded import EmbeddedRobot

ARIA_CONNECT_SERIAL_PREFIX = b"WMS2\r"  # ARIA's radio-modem string, serial links only

# (what, bytes) in the order AriaCoda sends them; OPEN and CLOSE carry int 1 as ARIA sends them
ARIA_SYNC: list[tuple[str, bytes]] = [
    ("SYNC0", encode_command(0)),
    ("SYNC1", encode_command(1)),
    ("SYNC2", encode_command(2)),
]
ARIA_OPEN: list[tuple[str, bytes]] = [
    ("OPEN", encode_command(Command.OPEN, 1)),
    ("CONFIG", encode_command(Command.CONFIG, 1)),
    ("BATTERYINFO", encode_command(Command.BATTERYINFO, 1)),
    ("SETV", encode_command(Command.SETV, 1500)),
    ("SETA", encode_command(Command.SETA, 300)),
    ("SETA-", encode_command(Command.SETA, -300)),
    ("SETRV", encode_command(Command.SETRV, 100)),
    ("SETRA", encode_command(Command.SETRA, 100)),
    ("SETRA-", encode_command(Command.SETRA, -100)),
]
ARIA_DRIVE: list[tuple[str, bytes]] = [
    ("ENABLE", encode_command(Command.ENABLE, 1)),
    ("VEL", encode_command(Command.VEL, 250)),
    ("PULSE", encode_command(Command.PULSE)),
]
ARIA_DISCONNECT: list[tuple[str, bytes]] = [
    ("ENABLE0", encode_command(Command.ENABLE, 0)),
    ("CLOSE", encode_command(Command.CLOSE, 1)),
]


@dataclass
class Recorder:
    """A `send` callback that keeps every packet the robot sent, in order (thread-safe)."""

    def __post_init__(self) -> None:
        self.reader = PacketReader()
        self.packets: list[Packet] = []
        self.raw = bytearray()
        self._lock = threading.Lock()

    def __call__(self, data: bytes) -> None:
        with self._lock:
            self.raw += data
            self.packets += self.reader.feed(data)

    def ids(self) -> list[int]:
        with self._lock:
            return [p.id for p in self.packets]

    def take(self) -> list[Packet]:
        with self._lock:
            out, self.packets = self.packets, []
            return out


@dataclass
class SimRobot:
    """A firmware on a fresh `SimClock`, a `Recorder` at the far end of its link: no threads, no sockets."""

    firmware: Firmware
    link: FaultyLink
    clock: SimClock
    sent: Recorder

    def send(self, *packets: bytes) -> None:
        for p in packets:
            self.link.receive(p)

    def command(self, number: int, arg: int | None = None) -> None:
        self.link.receive(encode_command(number, arg))

    def run(self, seconds: float, step: float = 0.1, pulse: bool = False) -> None:
        """Advance simulated time in steps, optionally PULSEing each step (a live host)."""
        for _ in range(int(round(seconds / step))):
            if pulse:
                self.command(Command.PULSE)
            self.clock.advance(step)

    def connect(self, enable: bool = True) -> None:
        """ARIA's handshake, OPEN and limit pushes, then ENABLE 1; the recorder is emptied."""
        for _, data in ARIA_SYNC + ARIA_OPEN + (ARIA_DRIVE[:1] if enable else []):
            self.send(data)
        self.sent.take()


def sim_robot(settings: RobotSettings | None = None, faults: Faults | None = None) -> SimRobot:
    clock = SimClock()
    fw = Firmware(settings or RobotSettings(), clock, faults or Faults())
    link, rec = FaultyLink(fw), Recorder()
    link.attach(rec)
    link.start()
    return SimRobot(fw, link, clock, rec)


STOP = [(Command.VEL, 0), (Command.RVEL, 0), (Command.ENABLE, 0)]  # the host's stop, as one write sends it


def from_the_stop(firmware: Firmware) -> list[tuple[int, int | None]]:
    """Every command the robot received from the host's stop (VEL 0, RVEL 0, ENABLE 0 in a row) on,
    in order; empty if no stop came. Motion judged against this is judged against the robot's own
    stop, not against a clock the host does not share."""
    names = [(c.command, c.arg) for _, c in firmware.commands()]
    starts = (i for i in range(len(names)) if names[i:i + len(STOP)] == STOP)
    return names[next(starts, len(names)):]


def motion_after_the_stop(firmware: Firmware) -> list[tuple[int, int | None]]:
    """Non-zero VEL or RVEL the robot received after the stop began: a safety defect if not empty."""
    return [(c, a) for c, a in from_the_stop(firmware) if c in (Command.VEL, Command.RVEL) and a]


def vel2_argument(left_mm_s: float, right_mm_s: float, divisor: int = 20) -> int:
    """VEL2's packed int as ARIA sends it: left wheel in the high byte, right in the low, signed bytes of
    `divisor` mm/s, the word a signed short."""
    left = max(-128, min(127, int(round(left_mm_s / divisor))))
    right = max(-128, min(127, int(round(right_mm_s / divisor))))
    word = ((left & 0xFF) << 8) | (right & 0xFF)
    return word - 0x10000 if word & 0x8000 else word


def decode_encoder(packet: Packet) -> EncoderCounts:
    """The encoder packet (0x90): two little-endian int32, left then right."""
    return EncoderCounts(*struct.unpack("<ii", packet.data))


def line_free_at(robot: PtyRobot) -> tuple[float, float]:
    """When each direction's last byte queued on the emulated line will have crossed (robot->host, host->robot)."""
    with robot._cond:
        return robot._tx.free_at, robot._rx.free_at


def odometry_world_pose(robot: EmbeddedRobot) -> tuple[float, float, float]:
    """Where an embedded robot's firmware odometry says it is, in the run's world frame (its start pose's)."""
    x_mm, y_mm, th = robot.firmware.odometry
    sx, sy, sth = robot.config.start_pose
    x, y, c, s = x_mm / 1000.0, y_mm / 1000.0, math.cos(sth), math.sin(sth)
    return sx + c * x - s * y, sy + s * x + c * y, sth + th
