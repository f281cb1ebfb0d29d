"""The run folder, written as the run goes so that a crash loses nothing up to the crash.

    runs/<YYYYmmdd-HHMMSS>/
      config.yaml    the effective config, written first
      ticks.csv      one row per tick, flushed every tick (true pose columns: NaN without a simulator)
      events.log     one timestamped line per event (connect, fault, stop), flushed every line
      run.mcap       Foxglove-viewable poses, true poses, telemetry, formation and events, flushed every tick
      summary.json   statistics, replaced atomically every `summary_every` ticks and at the end
      <robot>.wire.jsonl  the raw bytes of each captured link (`drivers.capture`), flushed every chunk

MCAP log and publish times, and the messages' own timestamps, are wall-clock UTC: the run's start
(its first tick) plus the run's t, so `--fast` runs sit at the real date too and the logs of two
agents on two laptops line up in a viewer as far as the laptops' clocks agree.

`run.mcap` is written unchunked: every message is a record of its own, on disk after each tick's flush.
A file whose writer never finished (a crash, a kill) has no summary section or footer, so indexed readers
(`mcap.reader.make_reader`) refuse it, but `mcap.stream_reader.StreamReader` reads every message up to the
last complete record and then raises `EndOfFile`; `iter_mcap_messages` does exactly that, and Foxglove
opens such files too (`mcap recover` rewrites one with an index).
"""

from __future__ import annotations

import csv
from collections import deque
import json
import math
import os
import time
from contextlib import ExitStack
from dataclasses import dataclass, fields
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Iterator, Mapping, Sequence, get_type_hints

import yaml
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from controllers.deployment import SETTLE_STEP
from drivers.odometry import wrap_angle
from drivers.capture import utc_text
from drivers.health import LinkState
from p3dx_hil.snapshot import ROBOT_FIELDS, RobotSnapshot, TickSnapshot

TICKS_CSV, EVENTS_LOG, RUN_MCAP, SUMMARY_JSON, CONFIG_YAML = (
    "ticks.csv", "events.log", "run.mcap", "summary.json", "config.yaml",
)
TICK_COLUMNS: tuple[str, ...] = (
    "step", "steps_total", "t", "ref_x", "ref_y", "phase", "separation", "min_separation",
    "separation_error", "min_separation_so_far", "deadline_misses", "stop_reason",
    "true_separation", "true_separation_error",
)
LAST_STEPS = 150  # the settled part of a run: RMS over the last 150 steps
WORLD_FRAME = "world"


def robot_column(robot: str, field: str) -> str:
    """The ticks.csv column of one robot field, e.g. `r0.x`."""
    return f"{robot}.{field}"


def csv_header(robot_names: Sequence[str]) -> list[str]:
    return [*TICK_COLUMNS, *(robot_column(n, f) for n in robot_names for f in ROBOT_FIELDS)]


def csv_row(tick: TickSnapshot) -> list[Any]:
    values = _tick_fields(tick)
    head = [values[c] for c in TICK_COLUMNS]
    return [_cell(v) for v in head + [getattr(r, f) for r in tick.robots for f in ROBOT_FIELDS]]


def new_run_dir(base: str | Path, suffix: str = "") -> Path:
    """Make and return a fresh `base/<YYYYmmdd-HHMMSS><suffix>[-n]/` folder (never reuses one)."""
    stamp = time.strftime("%Y%m%d-%H%M%S") + suffix
    Path(base).mkdir(parents=True, exist_ok=True)
    for n in range(1000):
        path = Path(base) / (stamp if n == 0 else f"{stamp}-{n}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"{base}: no free run folder name for {stamp}")


@dataclass
class ErrorStats:
    """RMS and maximum of a stream of separation errors."""

    ticks: int = 0
    sum_sq: float = 0.0
    max: float = 0.0

    def add(self, error: float) -> None:
        self.ticks += 1
        self.sum_sq += error * error
        self.max = max(self.max, error)

    def as_dict(self, unit: str = "m") -> dict[str, Any]:
        rms = math.sqrt(self.sum_sq / self.ticks) if self.ticks else None
        return {f"rms_{unit}": rms, f"max_{unit}": self.max if self.ticks else None, "ticks": self.ticks}


@dataclass
class LinkStats:
    sips_received: int = 0
    sip_rate_sum: float = 0.0
    checksum_errors: int = 0
    dropped_bytes: int = 0
    max_sip_age_s: float = 0.0
    ticks: int = 0
    unhealthy_ticks: int = 0
    link: LinkState = LinkState.OK
    dead_time: float = math.nan

    def add(self, robot: RobotSnapshot) -> None:
        self.ticks += 1
        self.dead_time = robot.dead_time
        self.sips_received, self.checksum_errors = robot.sips_received, robot.checksum_errors
        self.dropped_bytes, self.link = robot.dropped_bytes, robot.link
        self.sip_rate_sum += robot.sip_rate_hz
        self.max_sip_age_s = max(self.max_sip_age_s, robot.sip_age_s)
        self.unhealthy_ticks += robot.link != LinkState.OK

    def as_dict(self) -> dict[str, Any]:
        return {
            "sips_received": self.sips_received,
            "mean_sip_rate_hz": self.sip_rate_sum / self.ticks if self.ticks else None,
            "checksum_errors": self.checksum_errors,
            "dropped_bytes": self.dropped_bytes,
            "max_sip_age_s": self.max_sip_age_s,
            "unhealthy_ticks": self.unhealthy_ticks,
            "final_link": self.link,
            "dead_time_s": None if math.isnan(self.dead_time) else self.dead_time,
        }


class ErrorSeries:
    """One separation error folded tick by tick: overall, by phase, after the settle step, the last 150 steps."""

    def __init__(self, settle_step: int = SETTLE_STEP) -> None:
        self.settle_step = settle_step  # statistics "after step N": the formation has formed
        self.by_phase: dict[str, ErrorStats] = {}
        self.overall = ErrorStats()
        self.settled = ErrorStats()
        self.recent: deque[float] = deque(maxlen=LAST_STEPS)

    def add(self, step: int, phase: str, error: float) -> None:
        if not math.isfinite(error):
            return
        self.overall.add(error)
        self.by_phase.setdefault(phase, ErrorStats()).add(error)
        if step > self.settle_step:
            self.settled.add(error)
        self.recent.append(error)

    def as_dict(self) -> dict[str, Any]:
        recent = ErrorStats()
        for error in self.recent:
            recent.add(error)
        return {
            "all": self.overall.as_dict(),
            "by_phase": {phase: s.as_dict() for phase, s in self.by_phase.items()},
            f"last_{LAST_STEPS}_steps": recent.as_dict(),
            f"after_step_{self.settle_step}": self.settled.as_dict(),
        }


class RunStats:
    """What summary.json reports, folded tick by tick (no tick is kept but the last 150 errors)."""

    def __init__(self, robot_names: Sequence[str], settle_step: int = SETTLE_STEP) -> None:
        self.settle_step = settle_step
        self.odometric = ErrorSeries(settle_step)
        self.true = ErrorSeries(settle_step)  # from the simulators' true poses: what the formation really did
        self.heading = ErrorStats()  # |heading - the path's direction|, deg, every robot, after settle_step
        self.drift = {name: ErrorStats() for name in robot_names}
        self.links = {name: LinkStats() for name in robot_names}
        self.last: TickSnapshot | None = None
        self.min_separation = math.inf

    def add(self, tick: TickSnapshot) -> None:
        self.last = tick
        self.min_separation = min(self.min_separation, tick.min_separation)
        for robot in tick.robots:
            self.links[robot.name].add(robot)
            if tick.step > self.settle_step and math.isfinite(tick.path_heading):
                self.heading.add(abs(math.degrees(wrap_angle(robot.theta - tick.path_heading))))
            if math.isfinite(robot.drift):
                self.drift[robot.name].add(robot.drift)
        self.odometric.add(tick.step, tick.phase, tick.separation_error)
        self.true.add(tick.step, tick.phase, tick.true_separation_error)

    def summary(self) -> dict[str, Any]:
        last = self.last
        by_robot = {r.name: r for r in last.robots} if last else {}
        drift = {name: {**s.as_dict(), "final_m": by_robot[name].drift} for name, s in self.drift.items() if s.ticks}
        return _finite({
            "steps_done": last.step if last else 0,
            "steps_total": last.steps_total if last else None,
            "duration_s": last.t if last else 0.0,
            "separation_error": self.odometric.as_dict(),
            # the same from the simulators' true poses (null without one), and each odometry's drift from it
            "true_separation_error": self.true.as_dict() if self.true.overall.ticks else None,
            "odometry_drift": drift or None,
            "heading_from_path": {f"after_step_{self.settle_step}": self.heading.as_dict("deg")},
            "min_separation_m": self.min_separation,
            "final_separation_m": last.separation if last else None,
            "deadline_misses": last.deadline_misses if last else 0,
            "links": {name: s.as_dict() for name, s in self.links.items()},
        })


class RunRecorder:
    """Writes one run folder as the run goes; `finish` (idempotent) closes it, also after an exception.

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
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.robot_names = tuple(robot_names)
        self.source, self.summary_every = source, summary_every
        self.stats = RunStats(self.robot_names, settle_step)
        self.finished = False
        self.stop_reason: str | None = None
        self.summary: dict[str, Any] = {}
        self._ticks = 0
        self._last_t = 0.0
        self.start_utc_ns = time.time_ns()  # the UTC of the run's t = 0 (moved to the first tick by `start`)
        self._stack = ExitStack()
        try:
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
        except BaseException:
            self._stack.close()
            raise

    def _open(self, name: str) -> IO[str]:
        return self._stack.enter_context(open(self.out_dir / name, "w", encoding="utf-8", newline=""))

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
        self._csv.writerow(csv_row(tick))
        self._csv_file.flush()
        if self._mcap is not None:
            self._mcap.tick(tick)
        if self._ticks == 1 or self._ticks % self.summary_every == 0:
            self.write_summary()

    def event(self, t: float, kind: str, message: str) -> None:
        """One line in events.log (and on /events in the MCAP): UTC wall time, run time, kind, message.

        Kinds the Foxglove log panel colours: fault/error (error), stop/stale/safety (warning), others info.
        Events after `finish` are dropped."""
        if self.finished:
            return
        message = " ".join(str(message).split())
        wall = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        self._events.write(f"{wall} {t:9.3f}s {kind:<8} {message}\n")
        self._events.flush()
        if self._mcap is not None:
            self._mcap.log(t, kind, message)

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
        """Log why the run ended, write the final summary, close every file; later calls do nothing."""
        if self.finished:
            return self.summary
        last = self.stats.last
        reason = stop_reason or (last.stop_reason if last else None) or "ended"
        try:
            with self._stack:
                self.event(self._last_t, "stop", reason)
                self.stop_reason = reason
                self.write_summary()
        finally:
            self.finished = True
        return self.summary

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        if kind is not None and issubclass(kind, KeyboardInterrupt):
            self.finish("interrupted (Ctrl-C)")
        else:
            self.finish(f"error: {kind.__name__}: {exc}" if kind is not None else None)


class McapLog:
    """run.mcap: `/<robot>/pose` (foxglove.PoseInFrame), `/<robot>/true_pose` (a simulator's truth),
    `/<robot>/telemetry`, `/formation`, `/reference/pose` and `/events` (foxglove.Log); log time,
    publish time and timestamps are UTC: `start_utc_ns` plus the run's t. Flushed every tick."""

    def __init__(self, path: Path, robot_names: Sequence[str], start_utc_ns: int = 0) -> None:
        self.start_utc_ns = start_utc_ns
        self._file = open(path, "wb")
        self._writer = Writer(self._file, use_chunking=False, compression=CompressionType.NONE)
        self._writer.start(profile="", library="p3dx-hil")
        pose = self._schema("foxglove.PoseInFrame", POSE_IN_FRAME_SCHEMA)
        telemetry = self._schema(
            "p3dx_hil.RobotTelemetry", _dataclass_schema(RobotSnapshot, skip={"name"}, extra={"step": int})
        )
        formation = self._schema(
            "p3dx_hil.Formation",
            _dataclass_schema(TickSnapshot, skip={"robots", "reference"}, extra={"ref_x": float, "ref_y": float}),
        )
        self._pose = {n: self._channel(f"/{n}/pose", pose) for n in robot_names}
        self._true_pose = {n: self._channel(f"/{n}/true_pose", pose) for n in robot_names}
        self._telemetry = {n: self._channel(f"/{n}/telemetry", telemetry) for n in robot_names}
        self._formation = self._channel("/formation", formation)
        self._reference = self._channel("/reference/pose", pose)
        self._events = self._channel("/events", self._schema("foxglove.Log", LOG_SCHEMA))
        self._file.flush()

    def _schema(self, name: str, schema: dict[str, Any]) -> int:
        return self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())

    def _channel(self, topic: str, schema_id: int) -> int:
        return self._writer.register_channel(topic, "json", schema_id)

    def stamp(self, t: float) -> int:
        """UTC nanoseconds of run time t."""
        return self.start_utc_ns + round(t * 1e9)

    def _add(self, channel: int, t: float, payload: Mapping[str, Any]) -> None:
        ns = self.stamp(t)
        self._writer.add_message(channel, log_time=ns, publish_time=ns, data=json.dumps(_finite(payload)).encode())

    def tick(self, tick: TickSnapshot) -> None:
        ns = self.stamp(tick.t)
        for robot in tick.robots:
            self._add(self._pose[robot.name], tick.t, _pose_in_frame(ns, robot.x, robot.y, robot.theta))
            if math.isfinite(robot.true_x):
                self._add(self._true_pose[robot.name], tick.t,
                          _pose_in_frame(ns, robot.true_x, robot.true_y, robot.true_theta))
            telemetry = {f: getattr(robot, f) for f in ROBOT_FIELDS}
            self._add(self._telemetry[robot.name], tick.t, {"step": tick.step, **telemetry})
        formation = {k: v for k, v in _tick_fields(tick).items() if k in TICK_COLUMNS}
        self._add(self._formation, tick.t, formation)
        self._add(self._reference, tick.t, _pose_in_frame(ns, *tick.reference, 0.0))
        self._file.flush()

    def log(self, t: float, kind: str, message: str) -> None:
        level = LOG_LEVELS.get(kind, 2)
        self._add(self._events, t, {"timestamp": _time(self.stamp(t)), "level": level, "message": message, "name": kind,
                                    "file": "", "line": 0})
        self._file.flush()

    def close(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()


def iter_mcap_messages(path: str | Path) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """(topic, log_time ns, decoded JSON) of every complete message, also from a file never finished."""
    topics: dict[int, str] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    yield topics[record.channel_id], record.log_time, json.loads(record.data)
        except EndOfFile:
            return


LOG_LEVELS = {"fault": 4, "error": 4, "stop": 3, "stale": 3, "safety": 3}  # foxglove.Log: 2 INFO, 3 WARN, 4 ERROR
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}


def _numbers(*names: str) -> dict[str, Any]:
    return {"type": "object", "properties": {n: {"type": "number"} for n in names}}


POSE_IN_FRAME_SCHEMA: dict[str, Any] = {
    "title": "foxglove.PoseInFrame",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": {
            "type": "object",
            "properties": {"position": _numbers("x", "y", "z"), "orientation": _numbers("x", "y", "z", "w")},
        },
    },
}
LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
        "message": {"type": "string"},
        "name": {"type": "string"},
        "file": {"type": "string"},
        "line": {"type": "integer", "minimum": 0},
    },
}
_JSON_TYPES = {float: "number", int: "integer", bool: "boolean", str: "string", LinkState: "string"}


def _dataclass_schema(cls: type, skip: set[str], extra: Mapping[str, type]) -> dict[str, Any]:
    """A JSON schema of a snapshot's scalar fields, so Foxglove shows their types."""
    hints = {**get_type_hints(cls), **extra}
    names = [*extra, *(f.name for f in fields(cls) if f.name not in skip)]
    properties = {n: {"type": _JSON_TYPES.get(hints[n], ["string", "null"])} for n in names}
    return {"title": f"p3dx_hil.{cls.__name__}", "type": "object", "properties": properties}


def _time(ns: int) -> dict[str, int]:
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _pose_in_frame(ns: int, x: float, y: float, theta: float) -> dict[str, Any]:
    return {
        "timestamp": _time(ns),
        "frame_id": WORLD_FRAME,
        "pose": {
            "position": {"x": x, "y": y, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)},
        },
    }


def _tick_fields(tick: TickSnapshot) -> dict[str, Any]:
    values = {f.name: getattr(tick, f.name) for f in fields(tick)}
    values["ref_x"], values["ref_y"] = tick.reference
    return values


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    return int(value) if isinstance(value, bool) else value


def _finite(value: Any) -> Any:
    """JSON has no NaN or infinity: they become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def _config_text(config_dump: Mapping[str, Any], source: str) -> str:
    header = f"# effective config of this run (from {source})\n" if source else "# effective config of this run\n"
    return header + yaml.safe_dump(dict(config_dump), sort_keys=False)


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
