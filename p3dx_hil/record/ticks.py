"""ticks.csv: one row per tick, the run's columns then each robot's fields (`r0.x`, ...)."""

from __future__ import annotations

from dataclasses import fields
from typing import Any, Sequence

from p3dx_hil.snapshot import ROBOT_FIELDS, TickSnapshot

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

