"""Shared test fixtures: the protocol vectors shipped with the tests; the signals as a terminal leaves them."""

from __future__ import annotations

import signal

import pytest

import helpers


@pytest.fixture(scope="session")
def protocol_vectors() -> dict:
    return helpers.protocol_vectors()


@pytest.fixture(scope="session", autouse=True)
def terminal_signals():
    """SIGINT, SIGTERM and SIGHUP reach the commands the tests start as they would from a terminal. A suite started
    under `nohup` ignores SIGHUP, one started in the background of a script ignores SIGINT, and a child inherits an
    ignored signal (a command then rightly leaves it ignored: the tests that signal it would hang)."""
    wanted = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL, signal.SIGHUP: signal.SIG_DFL}
    before = {sig: signal.getsignal(sig) for sig in wanted}
    for sig, handler in wanted.items():
        if before[sig] is signal.SIG_IGN:
            signal.signal(sig, handler)
    yield
    for sig, handler in before.items():
        signal.signal(sig, handler)
