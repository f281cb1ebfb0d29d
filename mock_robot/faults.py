"""What goes wrong with one emulated robot: the plan, and the robot's own faults read from it.

One `Faults` plan names every fault (as the CLI and the run's YAML spell them). Two parties apply it:
the firmware applies the robot's own faults (SIP stream, wheels, odometry, battery, power), through
the methods below; `mock_robot.link.FaultyLink` applies the link's (drop, corrupt, latency,
disconnect, one client) at the transport's edge, so every transport sees them and the firmware
never does.

Times are seconds since the firmware was created (on a `SimClock(0)`: clock time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Faults:
    """What goes wrong, and when. The default is a perfect link and a robot that never fails."""

    # the link's (applied by FaultyLink)
    drop_rate: float = 0.0  # robot->host: probability that a byte is lost
    corrupt_rate: float = 0.0  # robot->host: probability that a byte is replaced by another value
    rx_drop_rate: float = 0.0  # host->robot, likewise
    rx_corrupt_rate: float = 0.0
    latency_s: float = 0.0  # added to each direction
    disconnect_at: float | None = None  # TCP: the socket is closed; pty/in-process: the robot stops answering
    disconnect_for: float | None = None  # how long the link stays down; None: for good
    # TCP: after the first client leaves no other is served: it connects and nothing answers (AMRISim does this)
    one_client: bool = False
    seed: int | None = None  # of the link's byte faults; None: drawn from the robot's seed
    # the robot's own (applied by the firmware)
    sip_stall: tuple[float, float] | None = None  # no SIPs from t1 to t2 (the robot keeps running)
    sips_stop_after: int | None = None  # after this many SIPs no more come, the link staying open (a hung controller)
    bad_checksum_every: int = 0  # every n-th SIP leaves with a wrong checksum
    header_noise_every: int = 0  # every n-th SIP is followed by FA FB F9: line noise shaped like a header (249 bytes)
    power_loss_at: float | None = None  # silence, then a fresh boot (NOSYNC, odometry 0,0,0)
    power_off_s: float = 1.0
    wheel_stall: tuple[float, float] | None = None  # a wheel blocked from t1 to t2: SIP stall bits set, wheels held
    pose_jump: tuple[float, float] | None = None  # (t, m): from t on XPOS reads m further (a garbled counter)
    battery_drop: tuple[float, float] | None = None  # (t, V): from t on the battery reads V
    stale_session: bool = False  # at power-on a session is still OPEN, streaming for a client that died without CLOSE

    # --- the robot's own ------------------------------------------------------------------------

    def sip_stalled(self, t: float) -> bool:
        return _within(self.sip_stall, t)

    def sips_stopped(self, sent: int) -> bool:
        return self.sips_stop_after is not None and sent >= self.sips_stop_after

    def sip_bytes(self, packet: bytes, number: int) -> bytes:
        """SIP `number` (1-based) as it leaves: its checksum broken, line noise after it, as planned."""
        if self.bad_checksum_every and number % self.bad_checksum_every == 0:
            packet = packet[:-1] + bytes(((packet[-1] + 1) & 0xFF,))
        if self.header_noise_every and number % self.header_noise_every == 0:
            packet += b"\xfa\xfb\xf9"
        return packet

    def wheel_stalled(self, t: float) -> bool:
        return _within(self.wheel_stall, t)

    def pose_offset_m(self, t: float) -> float:
        jump = self.pose_jump
        return jump[1] if jump is not None and t >= jump[0] else 0.0

    def battery_v(self, t: float) -> float | None:
        drop = self.battery_drop
        return drop[1] if drop is not None and t >= drop[0] else None

    def power_off(self, t: float) -> bool:
        start = self.power_loss_at
        return start is not None and start <= t < start + self.power_off_s

    def next_power_event(self, t: float) -> float:
        """The next time after t at which the power goes or comes back (inf: none)."""
        start = self.power_loss_at
        return _next_after(t, None if start is None else (start, start + self.power_off_s))

    # --- the link's -----------------------------------------------------------------------------

    def link_down(self, t: float) -> bool:
        start = self.disconnect_at
        if start is None or t < start:
            return False
        return self.disconnect_for is None or t < start + self.disconnect_for

    def next_link_event(self, t: float) -> float:
        """The next time after t at which the link goes down or comes back (inf: none)."""
        start, length = self.disconnect_at, self.disconnect_for
        if start is None:
            return math.inf
        return _next_after(t, (start,) if length is None else (start, start + length))


def _within(span: tuple[float, float] | None, t: float) -> bool:
    return span is not None and span[0] <= t < span[1]


def _next_after(t: float, times: tuple[float, ...] | None) -> float:
    if not times:  # no such fault: every tick asks (the firmware's next deadline)
        return math.inf
    return min((x for x in times if x > t), default=math.inf)
