"""One clock for the run loop, the driver's timers and the emulator.

With `WallClock` everything runs in real time on hardware. With `SimClock` time moves only when
someone sleeps on it, and every listener (an emulated robot's SIP timer and kinematics) runs inside
that call, so the whole chain steps in lock-step, deterministically, as fast as the CPU allows.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol


class Clock(Protocol):
    """Monotonic seconds and a way to wait."""

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...

    @property
    def simulated(self) -> bool: ...


class WallClock:
    """The host's monotonic clock."""

    simulated = False

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


class SimClock:
    """Simulated time: `sleep` advances it and runs the listeners at the new time.

    Listeners are called as `listener(now)` after every advance, in registration order; they must
    not sleep on this clock themselves.
    """

    simulated = True

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._listeners: list[Callable[[float], None]] = []
        self._lock = threading.RLock()

    def __getstate__(self) -> dict[str, object]:
        """A copy (pickle, deepcopy) is at the same time with the same listeners, and a lock of its own."""
        return {k: v for k, v in self.__dict__.items() if k != "_lock"}

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._lock = threading.RLock()

    def now(self) -> float:
        return self._now

    def sleep(self, seconds: float) -> None:
        self.advance(max(float(seconds), 0.0))

    def advance(self, seconds: float) -> None:
        with self._lock:
            self._now += seconds
            for listener in list(self._listeners):
                listener(self._now)

    def add_listener(self, listener: Callable[[float], None]) -> None:
        with self._lock:
            self._listeners.append(listener)

    def remove_listener(self, listener: Callable[[float], None]) -> None:
        with self._lock:
            if listener in self._listeners:
                self._listeners.remove(listener)
