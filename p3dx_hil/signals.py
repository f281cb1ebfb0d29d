"""Signals as exceptions, and the one stretch where Ctrl-C is held off: used by the CLI and the run loop.

Only the main thread may set handlers, and signals arrive only there: elsewhere these change nothing.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Callable, Iterator
from typing import Any


class Terminated(Exception):
    """SIGTERM arrived (raised in the main thread by the handler of `raising`)."""


@contextlib.contextmanager
def raising(signum: int, exception: Callable[[], BaseException], *, after: Any = None) -> Iterator[list[int]]:
    """Inside the block, `signum` raises `exception()`, so the way out stops the robots; yields the list of
    signals heard (a Ctrl-C inside a C extension's import surfaces as that import's ImportError).
    `after` is the handler left when the block ends (default: the one before it)."""
    heard: list[int] = []

    def handler(number: int, frame: object) -> None:
        heard.append(number)
        raise exception()

    with _handling(signum, handler, after):
        yield heard


@contextlib.contextmanager
def uninterrupted() -> Iterator[None]:
    """Ctrl-C is ignored inside, so a second one cannot cut a stop (or its records) short."""
    with _handling(signal.SIGINT, signal.SIG_IGN, None):
        yield


@contextlib.contextmanager
def _handling(signum: int, handler: Any, after: Any) -> Iterator[None]:
    try:
        previous = signal.signal(signum, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signum, previous if after is None else after)
