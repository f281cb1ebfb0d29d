"""Signals as exceptions, and the stretches where they are held off: used by the CLI and the run loop.

Every command that moves robots answers SIGINT, SIGTERM and SIGHUP alike: the signal becomes an exception
in the main thread, every way out of a run stops the robots on it, and the command says so in one line
and exits with the shell's code for the signal (130, 143, 129). Only the main thread may set handlers, and
signals arrive only there: elsewhere these change nothing.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Callable, Iterator
from typing import Any

# the signals that end a run: a Ctrl-C (KeyboardInterrupt), `kill` / a service manager, the terminal closing
ENDING = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Terminated(SystemExit):
    """SIGTERM or SIGHUP arrived (raised in the main thread by `terminating`'s handler).

    A `SystemExit` with the shell's code, 128 + the signal's number: no `except Exception` swallows it, and
    a program that does not catch it (a script driving `FormationEnv`) exits with that code, no traceback."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(128 + signum)
        self.signum = signum

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name


def exit_code(exc: BaseException) -> int:
    """The shell's code for a run ended by a signal's exception: 130 Ctrl-C, 143 SIGTERM, 129 SIGHUP."""
    return 128 + (exc.signum if isinstance(exc, Terminated) else signal.SIGINT)


def reason_of(exc: BaseException) -> str:
    """How a run (an episode, a session) that ended by `exc` is said to have ended."""
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (Ctrl-C)"
    if isinstance(exc, Terminated):
        return f"terminated ({exc.name})"
    return f"exception: {type(exc).__name__}: {exc}"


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
def terminating(*, after: Any = None, unless_handled: bool = False) -> Iterator[None]:
    """Inside the block SIGTERM and SIGHUP raise `Terminated`, as Ctrl-C raises KeyboardInterrupt.
    `unless_handled`: a signal whose handler is not the default one keeps it (a library's guard)."""
    def handler(number: int, frame: object) -> None:
        raise Terminated(number)

    with contextlib.ExitStack() as stack:
        for signum in (signal.SIGTERM, signal.SIGHUP):
            if not unless_handled or signal.getsignal(signum) is signal.SIG_DFL:
                stack.enter_context(_handling(signum, handler, after))
        yield


@contextlib.contextmanager
def uninterrupted() -> Iterator[None]:
    """Every ending signal is ignored inside, so a second one cannot cut a stop (or its records) short."""
    with contextlib.ExitStack() as stack:
        for signum in ENDING:
            stack.enter_context(_handling(signum, signal.SIG_IGN, None))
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
        # a handler set outside Python reads as None, and cannot be set back: the default stands in for it
        restore = previous if after is None else after
        signal.signal(signum, signal.SIG_DFL if restore is None else restore)
