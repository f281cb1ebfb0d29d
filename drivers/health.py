"""How a link is doing: the one vocabulary of link states, the health record, a rate meter."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from enum import Enum


class LinkState(str, Enum):
    """A robot link's state. A `str`, so CSV, MCAP, JSON and comparisons see the plain word ("ok")."""

    CONNECTING = "connecting"  # before the first session is ENABLEd
    OK = "ok"
    STALE = "stale"  # connected, but no good SIP within `stale_after`
    RECONNECTING = "reconnecting"  # after a fault, the session is being connected again
    FAULT = "fault"  # the link went bad and stays so (no reconnect, or it gave up)
    CLOSED = "closed"  # halted or closed: nothing moves the robot again

    def __str__(self) -> str:  # "ok", not "LinkState.OK" (what Python 3.11's StrEnum does)
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


@dataclass(frozen=True)
class LinkHealth:
    """How the link is doing, for dashboards, the supervisor and the run summary."""

    state: LinkState
    sip_rate_hz: float
    sips: int
    checksum_errors: int
    dropped_bytes: int
    last_sip_age: float | None
    fault: str | None = None


RATE_WINDOW_S = 1.0  # s: rates (SIPs, agents' messages) are counted over the last second


class RateMeter:
    """Events per second over the last `window` seconds: the intervals between them over their span.

    `min_span` keeps a burst (two messages 1 ms apart) from reading as a rate of 1000 Hz.
    """

    def __init__(self, window: float = RATE_WINDOW_S, min_span: float = 0.0) -> None:
        self.window, self.min_span = window, min_span
        self._times: deque[float] = deque()

    def add(self, now: float) -> None:
        times = self._times
        times.append(now)
        while times[0] < now - self.window:
            times.popleft()

    @property
    def last(self) -> float | None:
        """When the latest event came, or None before the first."""
        return self._times[-1] if self._times else None

    @property
    def rate(self) -> float:
        times = self._times
        if len(times) < 2:
            return 0.0
        span = max(times[-1] - times[0], self.min_span)
        return (len(times) - 1) / span if span > 0 else 0.0
