"""Raw wire capture: every chunk a link reads or writes, time stamped, one JSON line each, flushed.

A thin wrapper around the pyserial object the driver already uses (`CapturedLink`), so the codec and
the driver do not change and every link (serial, TCP, pty, in-process) is captured alike. The format
is the one of the AMRISim recording in `tests/data/amrisim/step_profile.wire.jsonl`, one object a line:

    {"t": 0.166327, "dir": "r2h", "hex": "fafb03000000"}

`t`: seconds on the driver's clock since the capture opened; `dir`: `h2r` host to robot, `r2h` robot
to host; `hex`: the bytes of one read or one write. Two additions, which readers of the plain format
skip: a first line `{"capture": "p3dx-hil", "version": 1, "robot", "url", "utc"}` (`utc`: the
wall-clock UTC of t = 0), and `{"t", "dir": "mark", "text"}` lines the runner writes (`first-read`,
`run-start`: ticks.csv's t = 0), so a replay can line the bytes up with the run's ticks. Each line is
flushed as it is written: a crash leaves every byte up to the crash readable.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import serial

from drivers.clock import Clock
from drivers.errors import InputError

log = logging.getLogger(__name__)

H2R, R2H, MARK = "h2r", "r2h", "mark"
FORMAT, VERSION = "p3dx-hil", 1
FIRST_READ, RUN_START = "first-read", "run-start"  # marks: the run's filters start; its tick t = 0


def utc_text(epoch_s: float) -> str:
    """ISO 8601 UTC with microseconds, e.g. 2026-12-15T20:11:42.123456Z."""
    return datetime.fromtimestamp(epoch_s, timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


class WireCapture:
    """One link's capture file. Thread-safe: the reader thread and the control thread both record."""

    def __init__(self, path: str | Path, clock: Clock, *, robot: str = "", url: str = "") -> None:
        self.path = Path(path)
        self._clock = clock
        self._lock = threading.Lock()
        self.failed: str | None = None  # why the capture stopped early (a full disk), if it did
        # "x": a capture is never written over (a resumed session's goes into a file of its own)
        self._file = open(self.path, "x", encoding="utf-8")  # noqa: SIM115 - open for the capture's life, closed by close()
        self.t0 = clock.now()
        self.utc0 = time.time()  # --fast: the run's start; t then counts simulated seconds
        self._line({"capture": FORMAT, "version": VERSION, "robot": robot, "url": url, "utc": utc_text(self.utc0)})

    def record(self, direction: str, data: bytes) -> None:
        if data:
            self._line({"t": self._clock.now() - self.t0, "dir": direction, "hex": bytes(data).hex()})

    def mark(self, text: str) -> None:
        self._line({"t": self._clock.now() - self.t0, "dir": MARK, "text": text})

    def _line(self, obj: dict[str, Any]) -> None:
        """Write one line; a failing disk ends the capture with a warning, never the link (a stop must go out)."""
        with self._lock:
            if self.failed is not None or self._file.closed:
                return
            try:
                self._file.write(json.dumps(obj) + "\n")
                self._file.flush()
            except (OSError, ValueError) as exc:
                self.failed = f"{self.path}: capture stopped: {exc}"
                log.warning("%s", self.failed)

    def close(self) -> None:
        with self._lock:
            try:
                self._file.close()
            except OSError as exc:
                self.failed = self.failed or f"{self.path}: capture stopped: {exc}"


class CapturedLink:
    """A pyserial link whose reads and writes are also recorded; everything else passes through."""

    def __init__(self, link: serial.SerialBase, capture: WireCapture) -> None:
        self.wrapped = link
        self.capture = capture

    def read(self, size: int = 1) -> bytes:
        data = self.wrapped.read(size)
        self.capture.record(R2H, data)
        return data

    def write(self, data: bytes) -> int | None:
        self.capture.record(H2R, data)  # before the write: the reply may be read before it returns
        return self.wrapped.write(data)

    @property
    def in_waiting(self) -> int:
        return self.wrapped.in_waiting

    @property
    def baudrate(self) -> int:
        return self.wrapped.baudrate

    @baudrate.setter
    def baudrate(self, value: int) -> None:
        self.wrapped.baudrate = value

    def __getattr__(self, name: str) -> Any:  # flush, close, timeout, reset_input_buffer, ...
        return getattr(self.wrapped, name)


def capturing(opener: Callable[..., serial.SerialBase], capture: WireCapture) -> Callable[..., CapturedLink]:
    """An opener (like `drivers.link.open_link`) whose links are captured; a reconnect appends to the same file."""

    def open_captured(url: str, **kwargs: Any) -> CapturedLink:
        return CapturedLink(opener(url, **kwargs), capture)

    return open_captured


@dataclass(frozen=True)
class Chunk:
    t: float
    direction: str
    data: bytes


@dataclass
class Capture:
    """A capture file read back: its header (empty for the plain format), chunks and marks in file order."""

    path: Path
    header: dict[str, Any] = field(default_factory=dict)
    chunks: list[Chunk] = field(default_factory=list)
    marks: dict[str, float] = field(default_factory=dict)

    def received(self) -> Iterator[Chunk]:
        return (c for c in self.chunks if c.direction == R2H)


def read_capture(path: str | Path, warn: Callable[[str], None] | None = None) -> Capture:
    """Read a capture (ours or the plain AMRISim format); a bad line is one `InputError` naming file and line.
    A last line without its line end is a write that was cut (a full disk, a kill): skipped, and `warn`ed about."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read the capture: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a text capture (byte offset {exc.start} is not UTF-8)") from None
    capture = Capture(path)
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        if warn is not None:
            warn(f"{path}:{len(lines)}: skipped, cut short (no line end; the capture stopped mid-write)")
        lines.pop()
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        where = f"{path}:{number}"
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(f"{where}: not JSON ({exc.msg} at column {exc.colno})") from None
        if not isinstance(obj, dict):
            raise InputError(f"{where}: expected an object like {{\"t\", \"dir\", \"hex\"}}, found {type(obj).__name__}")
        if "capture" in obj:
            capture.header = obj
            continue
        t, direction = obj.get("t"), obj.get("dir")
        if isinstance(t, bool) or not isinstance(t, (int, float)):
            raise InputError(f"{where}: \"t\" must be a number of seconds, found {t!r}")
        if direction == MARK:
            capture.marks.setdefault(str(obj.get("text", "")), float(t))
            continue
        if direction not in (H2R, R2H):
            raise InputError(f"{where}: \"dir\" must be \"h2r\" or \"r2h\", found {direction!r}")
        try:
            data = bytes.fromhex(obj.get("hex", ""))
        except (TypeError, ValueError) as exc:
            raise InputError(f"{where}: \"hex\" is not hexadecimal bytes ({exc})") from None
        capture.chunks.append(Chunk(float(t), direction, data))
    if not capture.chunks:
        example = '{"t": 0.1, "dir": "r2h", "hex": "fafb..."}'
        raise InputError(f"{path}: no captured bytes (expected lines like {example})")
    return capture
