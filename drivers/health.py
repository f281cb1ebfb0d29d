"""How a link is doing: the one vocabulary of link states and the health record."""

from __future__ import annotations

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

    __str__ = str.__str__  # "ok", not "LinkState.OK" (what Python 3.11's StrEnum does)
    __format__ = str.__format__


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

