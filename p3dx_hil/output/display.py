"""The live dashboard drawn by a process of its own, so that drawing it never holds the run loop's Python lock.

A frame of 16 robots is ~13 ms of Python (rich's layout and its ANSI); drawn by a thread of the run's process
it held the lock that the loop and every robot's reader thread need at each SIP, and a watched run's pose ages
grew by it (docs/benchmarks.md, "Real time at 16 robots"). Here the run's process only hands the latest tick
over, at most `REFRESH_HZ` times a second, from a thread that pickles it and sleeps in the pipe's write; the
display process (`python -m p3dx_hil.output`, niced: the robots come first) is a `Telemetry` fed from
the pipe, the same dashboard. What the run's process prints meanwhile is drawn above the dashboard, as rich's
`Live` does in-process. The display never holds the run up: a terminal frozen by Ctrl-S stalls only the
hand-over thread (the loop replaces the waiting tick), and a display process that dies ends nothing of the
run, whose every tick is in the run folder whatever the screen showed. Ctrl-C is the run's: the display
process ignores it and draws the final tick it is sent; it ends when the pipe does, even after a SIGKILL of
the run.
"""

from __future__ import annotations

import argparse
import os
import pickle
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import IO, Any

from p3dx_hil.config.run import RunConfig, SafetyConfig
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.snapshot import TickSnapshot
from p3dx_hil.output.telemetry import REFRESH_HZ, Telemetry

NICE = 5  # the display process's niceness over the run's: on a busy laptop the robots' SIPs come first
CLOSE_TIMEOUT_S = 5.0  # for the final frame to be drawn; a display process still there after it is killed
_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])  # where `p3dx_hil` is, installed or a checkout


class DisplayProcess(Listener):
    """The run's side of the dashboard in its own process (see the module's docstring).

    `output`: a terminal's device to draw on (default: this process's stdout, and then what this process
    prints goes above the dashboard); `size` (columns, lines): draw as on a terminal of that size (with
    `output` a plain file: a benchmark's /dev/null); `close_timeout`: how long `close` waits for the final
    frame before it kills the display process."""

    def __init__(self, *, stale_after: float = RunConfig.stale_after, safety_distance: float = RunConfig.safety_distance,
                 battery_warn: float = SafetyConfig.battery_warn, output: str | None = None,
                 size: tuple[int, int] | None = None, close_timeout: float = CLOSE_TIMEOUT_S) -> None:
        command = [sys.executable, "-m", "p3dx_hil.output", "--stale-after", repr(stale_after),
                   "--safety-distance", repr(safety_distance), "--battery-warn", repr(battery_warn)]
        if output is not None:
            command += ["--output", output]
        if size is not None:
            command += ["--size", f"{size[0]}x{size[1]}"]
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (_PACKAGE_ROOT, env.get("PYTHONPATH")) if p)
        self.process = subprocess.Popen(command, stdin=subprocess.PIPE, env=env)
        self._pipe: IO[bytes] = self.process.stdin  # type: ignore[assignment]
        self._lock = threading.Condition()
        self._latest: TickSnapshot | None = None  # the tick waiting to be handed over (a newer one replaces it)
        self._lines: list[str] = []  # what this process printed, in order, waiting too
        self._closing = False  # set by close: the next message is the last, the final one
        self._gone = False  # the display process stopped reading (died, or its terminal went away)
        self._streams: tuple[Any, Any] | None = None
        if output is None:  # this process's prints go above the dashboard, not through it
            self._streams = sys.stdout, sys.stderr
            sys.stdout, sys.stderr = _Above(self, sys.stdout), _Above(self, sys.stderr)
        self._close_timeout = close_timeout
        self._sender = threading.Thread(target=self._hand_over, name="display hand-over", daemon=True)
        self._sender.start()

    def on_tick(self, tick: TickSnapshot) -> None:
        """Keep the tick for the hand-over thread: one assignment under a lock no one holds for long."""
        with self._lock:
            self._latest = tick
            self._lock.notify()

    def print_above(self, text: str) -> None:
        """`text` drawn above the dashboard (what `print` in this process does while it is live)."""
        with self._lock:
            self._lines.append(text)
            self._lock.notify()

    def close(self, final: TickSnapshot | None = None, reason: str | None = None) -> None:
        """The final tick drawn and the display process ended (killed if it has not within `close_timeout` s);
        this process's prints back where they were. Safe to call twice."""
        with self._lock:
            if self._closing:
                return
            self._closing = True
            if final is not None:
                self._latest = final
            self._lock.notify()
        self._restore_streams()
        self._sender.join(self._close_timeout)
        try:
            self.process.wait(self._close_timeout)
        except subprocess.TimeoutExpired:  # its terminal frozen, or it hangs: the run's end must not wait on it
            self.process.kill()
            self.process.wait()
        if self._gone and self.process.returncode not in (0, None):
            print(f"p3dx-hil: the dashboard's process ended early (exit {self.process.returncode}); "
                  "the run's records are whole", file=sys.stderr)

    def __enter__(self) -> DisplayProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _hand_over(self) -> None:
        """The hand-over thread: printed lines and the latest tick down the pipe, at most REFRESH_HZ ticks a
        second; then the final message, and the pipe closed (the display process's cue to end)."""
        wait = 1.0 / REFRESH_HZ
        while True:
            with self._lock:
                while self._latest is None and not self._lines and not self._closing:
                    self._lock.wait()
                lines, self._lines = self._lines, []
                tick, self._latest = self._latest, None
                closing = self._closing
            messages: list[tuple[str, Any]] = [("print", line) for line in lines]
            messages += [("final", tick)] if closing else [("tick", tick)] if tick is not None else []
            if not self._send(messages) or closing:
                break
            if tick is not None:  # a frame's pace: nothing new is sent sooner (lines wait too, in order)
                with self._lock:
                    self._lock.wait_for(lambda: self._closing, wait)
        try:
            self._pipe.close()
        except OSError:
            pass

    def _send(self, messages: list[tuple[str, Any]]) -> bool:
        try:
            for message in messages:
                pickle.dump(message, self._pipe, protocol=pickle.HIGHEST_PROTOCOL)
            self._pipe.flush()
            return True
        except (OSError, ValueError):  # the display process is gone: the run goes on without a screen
            self._gone = True
            self._restore_streams()
            return False

    def _restore_streams(self) -> None:
        streams, self._streams = self._streams, None
        if streams is not None:
            sys.stdout, sys.stderr = streams


class _Above:
    """sys.stdout or sys.stderr of the run's process while the dashboard is live: whole lines go above it
    (the rest waits for its newline); anything else asked of the stream is the real one's."""

    def __init__(self, display: DisplayProcess, stream: Any) -> None:
        self._display, self._stream, self._partial = display, stream, ""

    def write(self, text: str) -> int:
        head, newline, self._partial = (self._partial + text).rpartition("\n")
        if newline:
            self._display.print_above(head + newline)
        return len(text)

    def flush(self) -> None:
        if self._partial:
            self._display.print_above(self._partial)
            self._partial = ""

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def serve(source: IO[bytes], telemetry: Telemetry) -> None:
    """The display process's loop: draw what the pipe brings until its final message or its end."""
    final: TickSnapshot | None = None
    try:
        while True:
            try:
                kind, value = pickle.load(source)
            except EOFError:  # the run's process is gone (even a SIGKILL closes the pipe)
                break
            if kind == "tick":
                telemetry.on_tick(value)
            elif kind == "print":
                telemetry.console.print(value, end="", markup=False, highlight=False, emoji=False)
            elif kind == "final":
                final = value
                break
    finally:
        telemetry.close(final)


def main(argv: list[str] | None = None) -> int:
    """The display process (`python -m p3dx_hil.output`): draw the ticks its stdin brings."""
    parser = argparse.ArgumentParser(prog="python -m p3dx_hil.output", description=__doc__.splitlines()[0])
    parser.add_argument("--stale-after", type=float, default=RunConfig.stale_after)
    parser.add_argument("--safety-distance", type=float, default=RunConfig.safety_distance)
    parser.add_argument("--battery-warn", type=float, default=SafetyConfig.battery_warn)
    parser.add_argument("--output", help="draw on this file or terminal device (default: stdout)")
    parser.add_argument("--size", help="COLUMNSxLINES: draw as on a terminal of that size")
    args = parser.parse_args(argv)
    for sig in (signal.SIGINT, signal.SIGTERM):  # ignored already if started by `python -m p3dx_hil.output`
        signal.signal(sig, signal.SIG_IGN)  # the run's: it stops the robots, then sends the final tick
    try:
        os.nice(NICE)
    except OSError:
        pass
    from rich.console import Console

    file = open(args.output, "w", encoding="utf-8") if args.output else None  # noqa: SIM115 (closed below)
    size = tuple(int(v) for v in args.size.lower().split("x")) if args.size else (None, None)
    console = Console(file=file, force_terminal=True if args.size else None, width=size[0], height=size[1])
    try:
        serve(sys.stdin.buffer, Telemetry(console, stale_after=args.stale_after,
                                          safety_distance=args.safety_distance, battery_warn=args.battery_warn))
    finally:
        if file is not None:
            file.close()
    return 0


def live_telemetry(stale_after: float = RunConfig.stale_after, safety_distance: float = RunConfig.safety_distance,
                   battery_warn: float = SafetyConfig.battery_warn) -> Listener:
    """What `run` shows: on a terminal the dashboard in its own process (in this one if none can be started),
    elsewhere (CI, a pipe) the plain lines."""
    from rich.console import Console

    console = Console()
    if console.is_terminal and sys.executable:  # (an embedded interpreter may not know its executable)
        try:
            return DisplayProcess(stale_after=stale_after, safety_distance=safety_distance, battery_warn=battery_warn)
        except OSError:
            pass
    return Telemetry(console, stale_after=stale_after, safety_distance=safety_distance, battery_warn=battery_warn)
