"""A run that writes no folder: the recorder's statistics and summary kept in memory, nothing on disk.

What an RL user asks for with `FormationEnv(record=False)`: a training run of 150k steps wrote 290 MB in 1350
folders, and the writes are a tenth of a step's time. The run's result (`RunResult.summary`: the separation
error, the links, how it ended) is the same as a recorded run's, without its files.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from controllers.deployment import SETTLE_STEP
from drivers.capture import utc_text
from p3dx_hil.core.snapshot import TickSnapshot
from p3dx_hil.record.stats import RunStats


class UnrecordedRun:
    """The run loop's first listener for a run without a folder: the same interface as `RunRecorder`
    (`start`, `event`, `summary`, `out_dir`), the same summary, no file."""

    def __init__(self, robot_names: Sequence[str], *, source: str = "", out_dir: str | Path = "",
                 settle_step: int = SETTLE_STEP) -> None:
        self.out_dir = Path(out_dir)  # where it would have been (the result names it), never made
        self.robot_names = tuple(robot_names)
        self.source = source
        self.stats = RunStats(self.robot_names, settle_step)
        self.stop_reason: str | None = None
        self.finished = False
        self.start_utc_ns = 0
        self.events: list[tuple[float, str, str]] = []  # what events.log would hold
        self.summary: dict[str, Any] = self._summary()

    def start(self, utc_ns: int | None = None) -> None:
        import time

        self.start_utc_ns = time.time_ns() if utc_ns is None else utc_ns

    def event(self, t: float, kind: str, message: str) -> None:
        if not self.finished:
            self.events.append((t, kind, message))

    def finish(self, stop_reason: str | None = None) -> dict[str, Any]:
        if not self.finished:
            last = self.stats.last
            self.stop_reason = stop_reason or (last.stop_reason if last else None) or "ended"
            self.event(last.t if last else 0.0, "stop", str(self.stop_reason))
            self.finished = True
            self.summary = self._summary()
        return self.summary

    def on_tick(self, tick: TickSnapshot) -> None:
        self.stats.add(tick)

    def on_event(self, t: float, kind: str, text: str) -> None:
        self.event(t, kind, text)

    def close(self, final: TickSnapshot | None, reason: str) -> None:
        self.finish(reason)

    def __enter__(self) -> UnrecordedRun:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish("closed")

    def _summary(self) -> dict[str, Any]:
        return {"finished": self.stop_reason is not None, "stop_reason": self.stop_reason,
                "config_source": self.source, "start_utc": utc_text(self.start_utc_ns / 1e9), **self.stats.summary()}
