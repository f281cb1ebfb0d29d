"""Small helpers the tests share (imported as `helpers`: pytest puts this folder on the path)."""

from __future__ import annotations

import time
from typing import Callable


def wait_until(condition: Callable[[], object], timeout: float = 5.0, what: str = "condition") -> None:
    """Poll `condition` on the wall clock until it holds; fail the test after `timeout` seconds.

    For threads and sockets only: a lock-step test advances its SimClock instead."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"{what} not met within {timeout:g} s"
        time.sleep(0.01)
