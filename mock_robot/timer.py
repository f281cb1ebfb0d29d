"""What makes emulated robots run in time: a `SimClock` listener, or one wall-clock ticker thread.

The ticker keeps a heap of each robot's next deadline (its next SIP slot, delayed bytes, a fault) and
sleeps until the earliest, so one thread serves many robots and a SIP leaves close to its slot.
Kinematics and the watchdog are integrated lazily to exact times, so they need no ticks of their own.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
from collections.abc import Callable
from typing import Protocol

from drivers.clock import Clock

BUSY_RETRY_S = 0.002  # a robot whose lock its transport holds is ticked again this much later


class Ticking(Protocol):
    """What runs on a clock: a firmware, or the faulty link in front of one."""

    clock: Clock
    on_deadline: Callable[..., None] | None  # set by a wall ticker: called (self, deadline) when it moves earlier

    def tick(self, now: float, wait: bool = True) -> float | None: ...

    def next_deadline(self) -> float: ...



class WallTicker:
    """One daemon thread that calls `tick(now)` of each robot (and link) at its next deadline."""

    def __init__(self, clock: Clock, max_sleep_s: float = 0.05) -> None:
        self.clock = clock
        self.max_sleep_s = max_sleep_s
        self._cond = threading.Condition()
        self._heap: list[tuple[float, int, Ticking]] = []
        self._due: dict[int, float] = {}  # id(firmware) -> the deadline its live heap entry holds
        self._robots: dict[int, Ticking] = {}
        self._seq = itertools.count()
        self._thread: threading.Thread | None = None

    def add(self, fw: Ticking) -> None:
        fw.on_deadline = self.schedule
        with self._cond:
            self._robots[id(fw)] = fw
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="p3dx-mock-ticker", daemon=True)
                self._thread.start()
        self.schedule(fw, fw.next_deadline())

    def remove(self, fw: Ticking) -> None:
        fw.on_deadline = None
        with self._cond:
            self._robots.pop(id(fw), None)
            self._due.pop(id(fw), None)

    def schedule(self, fw: Ticking, deadline: float) -> None:
        """(Re)schedule a robot whose deadline moved earlier; stale heap entries are skipped later."""
        if math.isinf(deadline):
            return
        with self._cond:
            if id(fw) not in self._robots or self._due.get(id(fw), math.inf) <= deadline:
                return
            self._due[id(fw)] = deadline
            heapq.heappush(self._heap, (deadline, next(self._seq), fw))
            self._cond.notify()

    def _run(self) -> None:
        while True:
            due: list[Ticking] = []
            with self._cond:
                if not self._robots:
                    self._thread = None
                    return
                now = self.clock.now()
                while self._heap and self._heap[0][0] <= now:
                    deadline, _, fw = heapq.heappop(self._heap)
                    if self._due.get(id(fw)) == deadline:
                        del self._due[id(fw)]
                        due.append(fw)
                if not due:
                    wait = self._heap[0][0] - now if self._heap else self.max_sleep_s
                    self._cond.wait(min(wait, self.max_sleep_s))
                    continue
            for fw in due:  # a robot busy with its input is not waited for (the others' SIPs are due too)
                due_next = fw.tick(self.clock.now(), wait=False)
                self.schedule(fw, self.clock.now() + BUSY_RETRY_S if due_next is None else due_next)


_tickers: dict[int, WallTicker] = {}
_tickers_lock = threading.Lock()


def attach(fw: Ticking) -> None:
    """Make `fw` run on its clock: a listener of a simulated clock, else the wall ticker of that clock."""
    clock = fw.clock
    if getattr(clock, "simulated", False):
        clock.add_listener(fw.tick)  # type: ignore[attr-defined]
        return
    with _tickers_lock:
        ticker = _tickers.setdefault(id(clock), WallTicker(clock))
    ticker.add(fw)


def detach(fw: Ticking) -> None:
    clock = fw.clock
    if getattr(clock, "simulated", False):
        clock.remove_listener(fw.tick)  # type: ignore[attr-defined]
        return
    with _tickers_lock:
        ticker = _tickers.get(id(clock))
    if ticker is not None:
        ticker.remove(fw)

