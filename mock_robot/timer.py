"""What makes emulated robots run in time: a `SimClock` listener, or one wall-clock thread that is also their
TCP ports' event loop.

The wall ticker keeps a heap of each robot's next deadline (its next SIP slot, delayed bytes, a fault) and
sleeps in a selector until the earliest, so one thread serves many robots and a SIP leaves close to its
slot. The TCP transport's sockets are watched by the same selector and their callbacks run on the same
thread, the deadlines checked after each: a burst of commands to a hundred robots (a run loop's tick, a
client's keep-alives) then holds a SIP back by one robot's input at most, where a reading thread per robot
made the ticker wait for the GIL behind all of them. Kinematics and the watchdog are integrated lazily to
exact times, so they need no ticks of their own.
"""

from __future__ import annotations

import heapq
import itertools
import math
import selectors
import socket
import threading
import time
from collections.abc import Callable
from typing import Protocol

from drivers.clock import Clock, WallClock

BUSY_RETRY_S = 0.002  # a robot whose lock its transport holds is ticked again this much later
SELECT_STEP_S = 0.001  # epoll's timeout is whole milliseconds, rounded up: a plain sleep does the last one
Watcher = Callable[[int], None]  # called with the selector's event mask of a watched socket


class Ticking(Protocol):
    """What runs on a clock: a firmware, or the faulty link in front of one."""

    clock: Clock
    on_deadline: Callable[..., None] | None  # set by a wall ticker: called (self, deadline) when it moves earlier

    def tick(self, now: float, wait: bool = True) -> float | None: ...

    def next_deadline(self) -> float: ...



class WallTicker:
    """One daemon thread that calls `tick(now)` of each robot (and link) at its next deadline, and runs the
    callbacks of the sockets watched with `watch`. It runs while it has robots, sockets or calls to make.

    `add`, `remove`, `schedule` and `post` may be called from any thread; `watch`, `modify` and `unwatch`
    only on the ticker's own (from a callback, or a call given to `post`)."""

    def __init__(self, clock: Clock, max_sleep_s: float = 0.05) -> None:
        self.clock = clock
        self.max_sleep_s = max_sleep_s
        self._lock = threading.Lock()
        self._heap: list[tuple[float, int, Ticking]] = []
        self._due: dict[int, float] = {}  # id(firmware) -> the deadline its live heap entry holds
        self._robots: dict[int, Ticking] = {}
        self._calls: list[Callable[[], None]] = []
        self._seq = itertools.count()
        self._thread: threading.Thread | None = None
        self._selector: selectors.BaseSelector | None = None  # the running thread's
        self._wake: socket.socket | None = None  # its write end of a socket pair the selector watches

    def add(self, fw: Ticking) -> None:
        fw.on_deadline = self.schedule
        with self._lock:
            self._robots[id(fw)] = fw
            self._running()
        self.schedule(fw, fw.next_deadline())

    def remove(self, fw: Ticking) -> None:
        fw.on_deadline = None
        with self._lock:
            self._robots.pop(id(fw), None)
            self._due.pop(id(fw), None)

    def schedule(self, fw: Ticking, deadline: float) -> None:
        """(Re)schedule a robot whose deadline moved earlier; stale heap entries are skipped later."""
        if math.isinf(deadline):
            return
        with self._lock:
            if id(fw) not in self._robots or self._due.get(id(fw), math.inf) <= deadline:
                return
            self._due[id(fw)] = deadline
            heapq.heappush(self._heap, (deadline, next(self._seq), fw))
            self._nudge()

    def post(self, call: Callable[[], None]) -> None:
        """Run `call` on the ticker's thread, soon (at once if this is that thread's turn)."""
        with self._lock:
            self._calls.append(call)
            self._running()
            self._nudge()

    def on_thread(self) -> bool:
        return threading.current_thread() is self._thread

    def watch(self, sock: socket.socket, events: int, callback: Watcher) -> None:
        assert self._selector is not None and self.on_thread()
        self._selector.register(sock, events, callback)

    def modify(self, sock: socket.socket, events: int, callback: Watcher) -> None:
        assert self._selector is not None and self.on_thread()
        key = self._selector.get_map().get(sock)
        if key is not None and (key.events != events or key.data is not callback):
            self._selector.modify(sock, events, callback)

    def unwatch(self, sock: socket.socket) -> None:
        assert self._selector is not None and self.on_thread()
        try:
            self._selector.unregister(sock)
        except (KeyError, ValueError):  # not watched (a closed socket that is not is a ValueError)
            pass

    def _running(self) -> None:
        """Under the lock: make sure the thread runs (it ends when it has nothing left)."""
        if self._thread is None or not self._thread.is_alive():
            self._thread = threading.Thread(target=self._run, name="p3dx-mock-ticker", daemon=True)
            self._thread.start()

    def _nudge(self) -> None:
        """Under the lock: wake the thread from its selector, unless this is the thread."""
        if self._wake is not None and threading.current_thread() is not self._thread:
            try:
                self._wake.send(b"\0")
            except OSError:  # the pair is full: it wakes anyway
                pass

    def _run(self) -> None:
        selector = selectors.DefaultSelector()
        woken, wake = socket.socketpair()
        woken.setblocking(False)
        wake.setblocking(False)
        selector.register(woken, selectors.EVENT_READ)
        with self._lock:
            self._selector, self._wake = selector, wake
        try:
            while True:
                with self._lock:
                    calls, self._calls = self._calls, []
                for call in calls:
                    call()
                timeout = self._tick_due()
                with self._lock:
                    if not self._robots and not self._calls and len(selector.get_map()) == 1:
                        self._thread = self._selector = self._wake = None
                        return
                if timeout < SELECT_STEP_S:  # the rest of the wait, shorter than the selector's step
                    events = selector.select(0)
                    if not events:
                        time.sleep(timeout)
                        continue
                else:  # woken up to a step early, never late: the rest is the branch above's
                    events = selector.select(timeout - SELECT_STEP_S)
                for key, mask in events:
                    if key.fileobj is woken:
                        try:
                            woken.recv(4096)
                        except BlockingIOError:
                            pass
                    elif selector.get_map().get(key.fd) is key:  # not unwatched (and closed) by an earlier callback
                        key.data(mask)
                        self._tick_due()  # the SIPs due first, before the next robot's input
        finally:
            selector.close()
            woken.close()
            wake.close()

    def _tick_due(self) -> float:
        """Tick every robot whose deadline has come; the seconds to sleep until the next one."""
        while True:
            due: list[Ticking] = []
            with self._lock:
                now = self.clock.now()
                while self._heap and self._heap[0][0] <= now:
                    deadline, _, fw = heapq.heappop(self._heap)
                    if self._due.get(id(fw)) == deadline:
                        del self._due[id(fw)]
                        due.append(fw)
                if not due:
                    return min(self._heap[0][0] - now, self.max_sleep_s) if self._heap else self.max_sleep_s
            for fw in due:  # a robot busy with its input is not waited for (the others' SIPs are due too)
                due_next = fw.tick(self.clock.now(), wait=False)
                self.schedule(fw, self.clock.now() + BUSY_RETRY_S if due_next is None else due_next)


_tickers: dict[int, WallTicker] = {}
_tickers_lock = threading.Lock()
_IO_CLOCK = WallClock()  # the loop of sockets whose robots run on a simulated clock


def ticker_of(clock: Clock) -> WallTicker:
    """The wall ticker of `clock` (made on first use); for a simulated clock, one that only serves sockets."""
    if getattr(clock, "simulated", False):
        clock = _IO_CLOCK
    with _tickers_lock:
        return _tickers.setdefault(id(clock), WallTicker(clock))


def attach(fw: Ticking) -> None:
    """Make `fw` run on its clock: a listener of a simulated clock, else the wall ticker of that clock."""
    clock = fw.clock
    if getattr(clock, "simulated", False):
        clock.add_listener(fw.tick)  # type: ignore[attr-defined]
        return
    ticker_of(clock).add(fw)


def detach(fw: Ticking) -> None:
    clock = fw.clock
    if getattr(clock, "simulated", False):
        clock.remove_listener(fw.tick)  # type: ignore[attr-defined]
        return
    with _tickers_lock:
        ticker = _tickers.get(id(clock))
    if ticker is not None:
        ticker.remove(fw)
