"""ticks.csv: one row per tick, the run's columns then each robot's fields (`r0.x`, ...); its writer
(`csv_header`, `csv_row`) and its reader (`read_ticks`, for `plot` and `replay`)."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import InputError
from p3dx_hil.core.snapshot import ROBOT_FIELDS, TickSnapshot
from p3dx_hil.record import TICKS_CSV

TICK_COLUMNS: tuple[str, ...] = (
    "step", "steps_total", "t", "ref_x", "ref_y", "phase", "separation", "min_separation",
    "separation_error", "min_separation_so_far", "deadline_misses", "stop_reason",
    "true_separation", "true_separation_error",
)


def robot_column(robot: str, field: str) -> str:
    """The ticks.csv column of one robot field, e.g. `r0.x`."""
    return f"{robot}.{field}"


def csv_header(robot_names: Sequence[str]) -> list[str]:
    return [*TICK_COLUMNS, *(robot_column(n, f) for n in robot_names for f in ROBOT_FIELDS)]


def csv_row(tick: TickSnapshot) -> list[Any]:
    values = tick_fields(tick)
    head = [values[c] for c in TICK_COLUMNS]
    return [_cell(v) for v in head + [getattr(r, f) for r in tick.robots for f in ROBOT_FIELDS]]


def tick_fields(tick: TickSnapshot) -> dict[str, Any]:
    values = {f.name: getattr(tick, f.name) for f in fields(tick)}
    values["ref_x"], values["ref_y"] = tick.reference
    return values


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    return int(value) if isinstance(value, bool) else value


TICK_NUMBERS = ("step", "t", "ref_x", "ref_y", "min_separation", "separation_error")
ROBOT_NUMBERS = ("x", "y", "theta", "v")
OPTIONAL_TICK_NUMBERS = ("true_separation_error",)  # a simulator's truth: NaN or absent without one
OPTIONAL_ROBOT_NUMBERS = ("true_x", "true_y", "drift", "sip_seq", "sip_at")
OPTIONAL_ROBOT_TEXTS = ("filter_steps",)  # what a replay redoes; absent in a run folder older than it


@dataclass(frozen=True)
class RunTrace:
    """The columns of ticks.csv a figure needs, as arrays."""

    columns: dict[str, np.ndarray]
    robots: tuple[str, ...]
    phases: tuple[str, ...]
    stop_reason: str
    texts: dict[str, tuple[str, ...]] = field(default_factory=dict)  # the text columns of OPTIONAL_ROBOT_TEXTS present

    def __getitem__(self, column: str) -> np.ndarray:
        return self.columns[column]

    def robot(self, name: str, field: str) -> np.ndarray:
        return self.columns[robot_column(name, field)]

    def known(self, column: str) -> np.ndarray | None:
        """An optional column (a simulator's truth) if it holds any number, else None."""
        values = self.columns.get(column)
        return values if values is not None and np.isfinite(values).any() else None


def read_ticks(path: str | Path, warn: Callable[[str], None] | None = None) -> RunTrace:
    """Read a ticks.csv, or raise InputError naming the file and the row and column that are wrong.

    A last line without its line end is a write that was cut (a run killed mid-row, a full disk): it is
    skipped, and `warn`ed about; the complete rows before it are the record."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file (a run folder holds {TICKS_CSV})") from None
    except OSError as exc:
        raise InputError(f"{path}: {exc.strerror or exc}") from None
    f = io.StringIO(_complete_lines(raw, path, warn), newline="")
    with f:
        reader = _Rows(f, path)
        header = next(reader, None)
        if not header:
            raise InputError(f"{path}: empty file, expected a header row")
        robots = tuple(c[: -len(".x")] for c in header if c.endswith(".x"))
        wanted = [*TICK_NUMBERS, *(robot_column(r, f) for r in robots for f in ROBOT_NUMBERS), "phase"]
        missing = [c for c in wanted if c not in header]
        if missing or not robots:
            raise InputError(f"{path}: header: missing column {(missing or ['<robot>.x'])[0]!r}")
        optional = [c for c in (*OPTIONAL_TICK_NUMBERS, *(robot_column(r, f) for r in robots for f in OPTIONAL_ROBOT_NUMBERS))
                    if c in header]
        texts = [robot_column(r, f) for r in robots for f in OPTIONAL_ROBOT_TEXTS if robot_column(r, f) in header]
        index = {c: header.index(c) for c in wanted + optional + texts}
        values: dict[str, list[float]] = {c: [] for c in wanted + optional if c != "phase"}
        text_values: dict[str, list[str]] = {c: [] for c in texts}
        phases: list[str] = []
        stop_reason = ""
        for row_number, row in enumerate(reader, 1):
            where = f"{path}: row {row_number} (line {reader.line_num})"
            if len(row) != len(header):
                raise InputError(f"{where}: found {len(row)} fields, expected {len(header)} like the header")
            for column, column_values in values.items():
                text = row[index[column]]
                column_values.append(math.nan if column in optional and not text else
                                     _number(text, f"{where}, column {column!r}"))
            for column, strings in text_values.items():
                strings.append(row[index[column]])
            phases.append(row[index["phase"]])
            if "stop_reason" in header:
                stop_reason = row[header.index("stop_reason")] or stop_reason
    if not phases:
        raise InputError(f"{path}: no tick rows after the header")
    columns = {c: np.asarray(v, dtype=float) for c, v in values.items()}
    return RunTrace(columns, robots, tuple(phases), stop_reason, {c: tuple(v) for c, v in text_values.items()})


def _complete_lines(raw: bytes, path: Path, warn: Callable[[str], None] | None) -> str:
    """The file as text, up to its last line end; one line naming the byte offset if it is not UTF-8."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: byte offset {exc.start}: found {raw[exc.start:exc.end]!r}, "
                         "expected UTF-8 text (is this a ticks.csv?)") from None
    end = text.rfind("\n") + 1
    if end == 0 and text:
        raise InputError(f"{path}: line 1: the header is cut short (no line end; the run stopped mid-write)")
    if end < len(text) and warn is not None:
        warn(f"{path}: line {text.count(chr(10)) + 1}: skipped, cut short (no line end; the run stopped mid-write)")
    return text[:end]


class _Rows:
    """csv.reader whose errors (a field past the size limit in a binary file) are InputErrors naming the line."""

    def __init__(self, f: io.StringIO, path: Path) -> None:
        self._reader, self._path = csv.reader(f), path

    @property
    def line_num(self) -> int:
        return self._reader.line_num

    def __iter__(self) -> _Rows:
        return self

    def __next__(self) -> list[str]:
        try:
            return next(self._reader)
        except csv.Error as exc:
            raise InputError(f"{self._path}: line {self._reader.line_num}: {exc} (is this a ticks.csv?)") from None


def _number(text: str, where: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{where}: found {text!r}, expected a number") from None
