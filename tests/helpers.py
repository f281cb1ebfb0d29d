"""Small helpers the tests share (imported as `helpers`: pytest puts this folder on the path)."""

from __future__ import annotations

import json
import math
import socket
import time
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

from drivers.sip import StandardSip

DATA = Path(__file__).parent / "data"
ANGLE = 2 * math.pi / 4096  # rad per THPOS unit


@cache
def protocol_vectors() -> dict[str, Any]:
    """tests/data/protocol_vectors.json: the byte-exact vectors of the wire protocol (read once)."""
    return json.loads((DATA / "protocol_vectors.json").read_text())


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (bound to port 0 and read back; for a peer that must be told its port
    before it binds, like a Zenoh endpoint or a roscore)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(condition: Callable[[], object], timeout: float = 5.0, what: str = "condition") -> None:
    """Poll `condition` on the wall clock until it holds; fail the test after `timeout` seconds.

    For threads and sockets only: a lock-step test advances its SimClock instead."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"{what} not met within {timeout:g} s"
        time.sleep(0.01)


def firmware_sip(x_mm, y_mm, th_rad, params, lvel=0, rvel=0, rotvel=None):
    """What the firmware would send for a pose in its own frame (wrapping like the counters)."""
    return StandardSip(
        xpos=round(x_mm / params.dist_conv_mm) % 32768,
        ypos=round(y_mm / params.dist_conv_mm) % 32768,
        thpos=(round(th_rad / ANGLE) + 2048) % 4096 - 2048,
        lvel=lvel,
        rvel=rvel,
        rotvel_x10=rotvel,
    )
