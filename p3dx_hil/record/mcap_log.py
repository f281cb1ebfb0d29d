"""run.mcap: Foxglove-viewable poses, true poses, telemetry, formation and events, flushed every tick.

MCAP log and publish times, and the messages' own timestamps, are wall-clock UTC: the run's start
(its first tick) plus the run's t, so `--fast` runs sit at the real date too and the logs of two
agents on two laptops line up in a viewer as far as the laptops' clocks agree.

`run.mcap` is written unchunked: every message is a record of its own, on disk after each tick's flush.
A file whose writer never finished (a crash, a kill) has no summary section or footer, so indexed readers
(`mcap.reader.make_reader`) refuse it, but `mcap.stream_reader.StreamReader` reads every message up to the
last complete record and then raises `EndOfFile`; `iter_mcap_messages` does exactly that, and Foxglove
opens such files too (`mcap recover` rewrites one with an index). A write that fails (a full disk) is cut
back to the last whole tick (`AppendFile`), and the summary is still tried at the close.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import fields
from pathlib import Path
from typing import IO, Any, cast, get_type_hints

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from drivers.health import LinkState
from p3dx_hil.core.snapshot import ROBOT_FIELDS, RobotSnapshot, TickSnapshot
from p3dx_hil.record.appendfile import AppendFile
from p3dx_hil.record.stats import finite
from p3dx_hil.record.ticks import TICK_COLUMNS, tick_fields

WORLD_FRAME = "world"


class McapLog:
    """run.mcap: `/<robot>/pose` (foxglove.PoseInFrame), `/<robot>/true_pose` (a simulator's truth),
    `/<robot>/telemetry`, `/formation`, `/reference/pose` and `/events` (foxglove.Log); log time,
    publish time and timestamps are UTC: `start_utc_ns` plus the run's t. Flushed every tick."""

    def __init__(self, path: Path, robot_names: Sequence[str], start_utc_ns: int = 0) -> None:
        self.start_utc_ns = start_utc_ns
        self._file = AppendFile(path)  # a failed flush (a full disk) leaves whole records only
        # the writer needs only write and tell of its stream
        self._writer = Writer(cast(IO[bytes], self._file), use_chunking=False, compression=CompressionType.NONE)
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
        self._writer.add_message(channel, log_time=ns, publish_time=ns, data=json.dumps(finite(payload)).encode())

    def tick(self, tick: TickSnapshot) -> None:
        ns = self.stamp(tick.t)
        for robot in tick.robots:
            self._add(self._pose[robot.name], tick.t, _pose_in_frame(ns, robot.x, robot.y, robot.theta))
            if math.isfinite(robot.true_x):
                self._add(self._true_pose[robot.name], tick.t,
                          _pose_in_frame(ns, robot.true_x, robot.true_y, robot.true_theta))
            telemetry = {f: getattr(robot, f) for f in ROBOT_FIELDS}
            self._add(self._telemetry[robot.name], tick.t, {"step": tick.step, **telemetry})
        formation = {k: v for k, v in tick_fields(tick).items() if k in TICK_COLUMNS}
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

