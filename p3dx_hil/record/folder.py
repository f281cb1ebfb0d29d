"""The run folder and `RunRecorder`, the run loop's listener that writes it as the run goes.

A folder that cannot be made or written is a `RunFolderError` (one line, before any robot is connected);
a write that fails during the run (a full disk) is a `RecordFault`: the run stops, and what was written
stays readable up to the last whole tick.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml

from controllers.deployment import SETTLE_STEP
from drivers.capture import utc_text
from drivers.errors import InputError
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.signals import Terminated, reason_of
from p3dx_hil.core.snapshot import TickSnapshot
from p3dx_hil.record import CONFIG_YAML, EVENTS_LOG, RUN_MCAP, SUMMARY_JSON, TICKS_CSV, cause
from p3dx_hil.record.appendfile import AppendFile
from p3dx_hil.record.mcap_log import McapLog
from p3dx_hil.record.stats import RunStats
from p3dx_hil.record.ticks import csv_header, csv_row


class RunFolderError(InputError):
    """The run folder cannot be made or written (a file in the way, a read-only or full disk)."""


class RecordFault(OSError):
    """The run folder stopped taking writes during the run (a full disk): `str()` says which and after which step."""


def new_run_dir(base: str | Path, suffix: str = "", where: str = "runs folder") -> Path:
    """Make and return a fresh `base/<YYYYmmdd-HHMMSS><suffix>[-n]/` folder (never reuses one); `where`
    names `base` in the one line of a RunFolderError (e.g. the config key it came from)."""
    stamp = time.strftime("%Y%m%d-%H%M%S") + suffix
    try:
        Path(base).mkdir(parents=True, exist_ok=True)
        for n in range(1000):
            path = Path(base) / (stamp if n == 0 else f"{stamp}-{n}")
            try:
                path.mkdir()
                return path
            except FileExistsError:
                continue
    except OSError as exc:
        raise RunFolderError(f"{where} {base}: {cause(exc, Path(base))}") from None
    raise RunFolderError(f"{where} {base}: no free run folder name for {stamp}")


class RunRecorder(Listener):
    """Writes one run folder as the run goes; `finish` (idempotent) closes it, also after an exception.
    As the run loop's listener: `on_tick` is `record`, `on_event` is `event`, `close` is `finish`.

    Usage: `with RunRecorder(dir, config.to_dict(), names, source=config.source) as rec:` then
    `rec.event(t, "connect", ...)`, `rec.record(tick)` every tick, `rec.finish(reason)` (or leave the block).
    """

    def __init__(
        self,
        out_dir: str | Path,
        config_dump: Mapping[str, Any],
        robot_names: Sequence[str],
        *,
        source: str = "",
        mcap: bool = True,
        summary_every: int = 10,
        settle_step: int = SETTLE_STEP,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.robot_names = tuple(robot_names)
        self.source, self.summary_every = source, summary_every
        offsets = [tuple(r["offset"]) for r in config_dump.get("robots", ()) if isinstance(r, Mapping) and "offset" in r]
        self.stats = RunStats(self.robot_names, settle_step, offsets if len(offsets) == len(self.robot_names) else None)
        self.finished = False
        self.stop_reason: str | None = None
        self.summary: dict[str, Any] = {}
        self._ticks = 0
        self._last_t = 0.0
        self._recorded_step = 0  # the last step every file holds whole
        self.fault: str | None = None  # why the folder stopped taking writes (a full disk), if it did
        self.start_utc_ns = time.time_ns()  # the UTC of the run's t = 0 (moved to the first tick by `start`)
        self._stack = contextlib.ExitStack()
        try:  # config.yaml, written first, is the probe: a folder that takes it takes the others
            self.out_dir.mkdir(parents=True, exist_ok=True)
            _write_atomically(self.out_dir / CONFIG_YAML, _config_text(config_dump, source))
            self._csv_file = self._open(TICKS_CSV)
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(csv_header(self.robot_names))
            self._csv_file.flush()
            self._events = self._open(EVENTS_LOG)
            self._mcap = McapLog(self.out_dir / RUN_MCAP, self.robot_names, self.start_utc_ns) if mcap else None
            if self._mcap is not None:
                self._stack.callback(self._mcap.close)
            self.write_summary()
        except BaseException as exc:
            with contextlib.suppress(OSError):  # the cause below is the one to tell
                self._stack.close()
            if isinstance(exc, OSError):
                raise RunFolderError(f"run folder {self.out_dir}: {cause(exc, self.out_dir)}") from None
            raise

    def _open(self, name: str) -> AppendFile:
        return self._stack.enter_context(AppendFile(self.out_dir / name))

    def _fault(self, exc: OSError) -> RecordFault:
        """The folder stopped taking writes: remembered (the summary's stop reason), and raised to stop the run."""
        if self.fault is None:
            self.fault = f"run folder {self.out_dir}: {cause(exc, self.out_dir)} after step {self._recorded_step}"
        return RecordFault(self.fault)

    def start(self, utc_ns: int | None = None) -> None:
        """The run's t = 0 is now (its first tick): from here on every record is stamped UTC of t = 0 plus t."""
        self.start_utc_ns = time.time_ns() if utc_ns is None else utc_ns
        if self._mcap is not None:
            self._mcap.start_utc_ns = self.start_utc_ns

    def record(self, tick: TickSnapshot) -> None:
        """Append one tick to every file (flushed before return)."""
        if self.finished:
            raise RuntimeError(f"{self.out_dir}: recorder already finished")
        if tuple(r.name for r in tick.robots) != self.robot_names:
            raise ValueError(f"tick robots {[r.name for r in tick.robots]} != recorder's {list(self.robot_names)}")
        self._last_t = tick.t
        self._ticks += 1
        self.stats.add(tick)
        try:
            self._csv.writerow(csv_row(tick))
            self._csv_file.flush()
            if self._mcap is not None:
                self._mcap.tick(tick)
            if self._ticks == 1 or self._ticks % self.summary_every == 0:
                self.write_summary()
        except OSError as exc:
            raise self._fault(exc) from exc
        self._recorded_step = tick.step

    def event(self, t: float, kind: str, message: str) -> None:
        """One line in events.log (and on /events in the MCAP): UTC wall time, run time, kind, message.

        Kinds the Foxglove log panel colours: fault/error (error), stop/stale/safety (warning), others info.
        Events after `finish` are dropped."""
        if self.finished:
            return
        message = " ".join(str(message).split())
        wall = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        try:
            self._events.write(f"{wall} {t:9.3f}s {kind:<8} {message}\n")
            self._events.flush()
            if self._mcap is not None:
                self._mcap.log(t, kind, message)
        except OSError as exc:
            raise self._fault(exc) from exc

    def write_summary(self) -> dict[str, Any]:
        self.summary = {
            "finished": self.stop_reason is not None,
            "stop_reason": self.stop_reason,
            "config_source": self.source,
            "start_utc": utc_text(self.start_utc_ns / 1e9),
            **self.stats.summary(),
        }
        _write_atomically(self.out_dir / SUMMARY_JSON, json.dumps(self.summary, indent=2) + "\n")
        return self.summary

    def finish(self, stop_reason: str | None = None) -> dict[str, Any]:
        """Log why the run ended, write the final summary, close every file; later calls do nothing.

        After a fault (a full disk) each of these is still tried, as far as the disk allows, and its
        failure dropped: the fault is the reason, already raised."""
        if self.finished:
            return self.summary
        earlier = self.fault
        last = self.stats.last
        self.stop_reason = self.fault or stop_reason or (last.stop_reason if last else None) or "ended"
        try:
            with self._stack:  # then every file is closed (run.mcap's summary written), whatever fails
                for write in (lambda: self.event(self._last_t, "stop", str(self.stop_reason)), self.write_summary):
                    try:
                        write()
                    except OSError as exc:  # as far as the disk allows
                        self._fault(exc)
        except OSError as exc:
            self._fault(exc)
        finally:
            self.finished = True
        if earlier is None and self.fault is not None:  # the disk filled at the close
            raise RecordFault(self.fault)
        return self.summary

    def on_tick(self, tick: TickSnapshot) -> None:
        self.record(tick)

    def on_event(self, t: float, kind: str, text: str) -> None:
        self.event(t, kind, text)

    def close(self, final: TickSnapshot | None, reason: str) -> None:
        self.finish(reason)

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if exc is not None and isinstance(exc, (KeyboardInterrupt, Terminated)):
            self.finish(reason_of(exc))
        else:
            self.finish(f"error: {type(exc).__name__}: {exc}" if exc is not None else None)



def _config_text(config_dump: Mapping[str, Any], source: str) -> str:
    header = f"# effective config of this run (from {source})\n" if source else "# effective config of this run\n"
    return header + yaml.safe_dump(dict(config_dump), sort_keys=False)


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
    except OSError:
        tmp.unlink(missing_ok=True)  # what a full disk took of it, given back
        raise
    os.replace(tmp, path)
