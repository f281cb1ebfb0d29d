"""Fault injection for one emulated robot, at the firmware's I/O edge so every transport sees it.

Times are seconds since the firmware was created (on a `SimClock(0)`: clock time). Everything random
draws from one seeded Generator, so a faulty run replays exactly.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Faults:
    """What goes wrong, and when. The default is a perfect link and a robot that never fails."""

    drop_rate: float = 0.0  # robot->host: probability that a byte is lost
    corrupt_rate: float = 0.0  # robot->host: probability that a byte is replaced by another value
    rx_drop_rate: float = 0.0  # host->robot, likewise
    rx_corrupt_rate: float = 0.0
    latency_s: float = 0.0  # added to each direction
    sip_stall: tuple[float, float] | None = None  # no SIPs from t1 to t2 (the robot keeps running)
    sips_stop_after: int | None = None  # after this many SIPs no more come, the link staying open (a hung controller)
    bad_checksum_every: int = 0  # every n-th SIP leaves with a wrong checksum
    header_noise_every: int = 0  # every n-th SIP is followed by FA FB F9: line noise shaped like a header (249 bytes)
    disconnect_at: float | None = None  # TCP: the socket is closed; pty/in-process: the robot stops answering
    disconnect_for: float | None = None  # how long the link stays down; None: for good
    power_loss_at: float | None = None  # silence, then a fresh boot (NOSYNC, odometry 0,0,0)
    power_off_s: float = 1.0
    wheel_stall: tuple[float, float] | None = None  # a wheel blocked from t1 to t2: SIP stall bits set, wheels held
    pose_jump: tuple[float, float] | None = None  # (t, m): from t on XPOS reads m further (a garbled counter)
    battery_drop: tuple[float, float] | None = None  # (t, V): from t on the battery reads V
    seed: int | None = None  # None: the robot's seed
    stale_session: bool = False  # at power-on a session is still OPEN, streaming for a client that died without CLOSE
    # TCP: after the first client leaves no other is served: it connects and nothing answers (AMRISim does this)
    one_client: bool = False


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

    def clear(self) -> None:
        self._items.clear()


class FaultInjector:
    """Applies a `Faults` plan: mangles bytes, and answers 'is the link/SIP stream/power up at t?'."""

    def __init__(self, faults: Faults, rng: np.random.Generator) -> None:
        self.faults = faults
        self.rng = rng
        self.bytes_dropped = 0
        self.bytes_corrupted = 0

    def outbound(self, data: bytes) -> bytes:
        return self._mangle(data, self.faults.drop_rate, self.faults.corrupt_rate)

    def inbound(self, data: bytes) -> bytes:
        return self._mangle(data, self.faults.rx_drop_rate, self.faults.rx_corrupt_rate)

    def _mangle(self, data: bytes, drop: float, corrupt: float) -> bytes:
        if not (drop or corrupt) or not data:
            return data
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

    def sip_stalled(self, t: float) -> bool:
        span = self.faults.sip_stall
        return span is not None and span[0] <= t < span[1]

    def sips_stopped(self, sent: int) -> bool:
        limit = self.faults.sips_stop_after
        return limit is not None and sent >= limit

    def sip_bytes(self, packet: bytes, number: int) -> bytes:
        """SIP `number` (1-based) as it leaves: its checksum broken, line noise after it, as planned."""
        f = self.faults
        if f.bad_checksum_every and number % f.bad_checksum_every == 0:
            packet = packet[:-1] + bytes(((packet[-1] + 1) & 0xFF,))
        if f.header_noise_every and number % f.header_noise_every == 0:
            packet += b"\xfa\xfb\xf9"
        return packet

    def wheel_stalled(self, t: float) -> bool:
        span = self.faults.wheel_stall
        return span is not None and span[0] <= t < span[1]

    def pose_offset_m(self, t: float) -> float:
        jump = self.faults.pose_jump
        return jump[1] if jump is not None and t >= jump[0] else 0.0

    def battery_v(self, t: float) -> float | None:
        drop = self.faults.battery_drop
        return drop[1] if drop is not None and t >= drop[0] else None

    def link_down(self, t: float) -> bool:
        start = self.faults.disconnect_at
        if start is None or t < start:
            return False
        length = self.faults.disconnect_for
        return length is None or t < start + length

    def power_off(self, t: float) -> bool:
        start = self.faults.power_loss_at
        return start is not None and start <= t < start + self.faults.power_off_s

    def next_event(self, t: float) -> float:
        """The next time after t at which a scheduled fault starts or ends."""
        f = self.faults
        times = [f.disconnect_at, f.power_loss_at]
        if f.disconnect_at is not None and f.disconnect_for is not None:
            times.append(f.disconnect_at + f.disconnect_for)
        if f.power_loss_at is not None:
            times.append(f.power_loss_at + f.power_off_s)
        future = [x for x in times if x is not None and x > t]
        return min(future, default=math.inf)
