"""`export`: a run folder (ticks.csv, events.log) as a ROS 1 bag or a ROS 2 bag (MCAP storage), written with
the rosbags library (pure Python, no ROS), on the topics `run --ros` publishes (`p3dx_hil.ros.formation`).

Each tick's row becomes the TickSnapshot it was written from, so both go through the same conversion.
Times: the run's start (summary.json's `start_utc`, else the first event's wall time less its t) plus t,
as run.mcap's. ROS 2's types are ROS 1's under `msg/`; the events are rcl_interfaces/msg/Log there.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections.abc import Callable, Iterable
from dataclasses import MISSING, dataclass, fields
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import InputError
from drivers.health import LinkState
from p3dx_hil.core.snapshot import RobotSnapshot, TickSnapshot
from p3dx_hil.record import CONFIG_YAML, EVENTS_LOG, SUMMARY_JSON, TICKS_CSV
from p3dx_hil.record.ticks import read_ticks
from p3dx_hil.ros.formation import FormationTopics, Message, Stamp, Topic, stamp_of

LOOK_AHEAD_DEFAULT = 0.3  # RunConfig's, for a folder without config.yaml
TF_MESSAGE_TEXT = "geometry_msgs/TransformStamped[] transforms\n"  # tf2_msgs/TFMessage (not in rosbags' noetic store)
TF_MESSAGE_MD5 = "94810edda583a504dfda3829e70d7eec"  # ROS 1's generated tf2_msgs/TFMessage
ROS2_LOG_LEVELS = {1: 10, 2: 20, 4: 30, 8: 40, 16: 50}  # rosgraph_msgs/Log -> rcl_interfaces/msg/Log
_EVENT_LINE = re.compile(r"^(\S+) +(-?\d+(?:\.\d*)?)s (\S+)(?: +(.*))?$")


@dataclass(frozen=True)
class Event:
    t: float
    kind: str
    text: str
    wall: str


@dataclass(frozen=True)
class RunRecord:
    """What a bag is made of: the run's robots, controlled point, start (UTC ns), ticks and events."""

    robots: tuple[str, ...]
    look_ahead: float
    start_ns: int
    ticks: list[TickSnapshot]
    events: list[Event]

    def messages(self) -> list[Message]:
        """Every message in time order (at one time: /tf_static, the ticks', the events')."""
        topics = FormationTopics(self.robots, self.look_ahead)
        out = [(0.0, 0, n, m) for n, m in enumerate([topics.static(stamp_of(self.start_ns, 0.0))])]
        for tick in self.ticks:
            out += [(tick.t, 1, len(out), m) for m in topics.tick(tick, stamp_of(self.start_ns, tick.t))]
        out += [(e.t, 2, len(out), topics.event(e.kind, e.text, stamp_of(self.start_ns, e.t))) for e in self.events]
        return [m for *_, m in sorted(out, key=lambda item: item[:3])]

    def topics(self) -> list[Topic]:
        return FormationTopics(self.robots, self.look_ahead).topics()


def read_run(folder: Path, warn: Callable[[str], None] | None = None) -> RunRecord:
    """The run folder's ticks and events, or one InputError naming the file, line and what is wrong."""
    if not folder.is_dir():
        raise InputError(f"{folder}: no such run folder" if not folder.exists() else f"{folder}: not a folder")
    trace = read_ticks(folder / TICKS_CSV, warn)  # checks the header, every row's numbers, a cut last line
    ticks = list(_snapshots(folder / TICKS_CSV, trace.robots, len(trace.phases)))
    events = _events(folder / EVENTS_LOG)
    return RunRecord(trace.robots, _look_ahead(folder / CONFIG_YAML), _start_ns(folder / SUMMARY_JSON, events), ticks, events)


def _snapshots(path: Path, robots: tuple[str, ...], rows: int) -> Iterable[TickSnapshot]:
    text = path.read_text(encoding="utf-8")
    reader = csv.DictReader(io.StringIO(text, newline=""))
    for n, row in enumerate(reader, 1):
        if n > rows:  # a cut last line, which read_ticks skipped
            return
        where = f"{path}: row {n}"
        robot_snaps = tuple(RobotSnapshot(name=r, **_values(RobotSnapshot, row, where, f"{r}.", skip={"name"})) for r in robots)
        values = _values(TickSnapshot, row, where, "", skip={"robots", "reference"})
        ref = (_number(row.get("ref_x", ""), where, "ref_x"), _number(row.get("ref_y", ""), where, "ref_y"))
        yield TickSnapshot(robots=robot_snaps, reference=ref, **values)


def _values(cls: type, row: dict[str, str], where: str, prefix: str, skip: set[str]) -> dict[str, Any]:
    """The dataclass's fields from the row's cells by their declared type; a column not written is its
    default (NaN, 0, "" where the field has none)."""
    out: dict[str, Any] = {}
    for f in fields(cls):
        if f.name in skip:
            continue
        name, kind = prefix + f.name, str(f.type)
        cell = row.get(name)
        if cell is None or cell == "":
            default = f.default if f.default is not MISSING else None
            out[f.name] = default if default is not None or "None" in kind else _empty(kind)
        elif kind.startswith("float"):
            out[f.name] = _number(cell, where, name)
        elif kind.startswith("int") or kind == "bool":
            number = _number(cell, where, name)
            if not number.is_integer():
                raise InputError(f"{where}, column {name!r}: found {cell!r}, expected an integer")
            out[f.name] = bool(number) if kind == "bool" else int(number)
        elif kind == "LinkState":
            try:
                out[f.name] = LinkState(cell)
            except ValueError:
                raise InputError(f"{where}, column {name!r}: found {cell!r}, expected one of "
                                 f"{', '.join(s.value for s in LinkState)}") from None
        else:
            out[f.name] = cell
    return out


def _empty(kind: str) -> Any:
    return math.nan if kind.startswith("float") else False if kind == "bool" else 0 if kind.startswith("int") else ""


def _number(text: str, where: str, column: str) -> float:
    if text == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise InputError(f"{where}, column {column!r}: found {text!r}, expected a number") from None


def _events(path: Path) -> list[Event]:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file (a run folder holds {EVENTS_LOG})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: {getattr(exc, 'strerror', None) or exc}") from None
    out = []
    for n, line in enumerate(lines, 1):
        match = _EVENT_LINE.match(line)
        if match is None:
            raise InputError(f"{path}: line {n}: found {line[:60]!r}, expected 'UTC T.TTTs KIND MESSAGE'")
        wall, t, kind, text = match.groups()
        out.append(Event(float(t), kind, text or "", wall))
    return out


def _start_ns(summary: Path, events: list[Event]) -> int:
    """UTC ns of t = 0: summary.json's start_utc (microseconds), else the first event's wall second less its t."""
    try:
        start = json.loads(summary.read_text()).get("start_utc")
        return _utc_ns(start) if isinstance(start, str) else _from_events(events, summary)
    except (OSError, ValueError):
        return _from_events(events, summary)


def _from_events(events: list[Event], summary: Path) -> int:
    for e in events:
        try:
            return _utc_ns(e.wall) - round(e.t * 1e9)
        except ValueError:
            continue
    raise InputError(f"{summary}: no start_utc, and no event with a UTC time to take the run's start from")


def _utc_ns(text: str) -> int:
    for form in ("%Y-%m-%dT%H:%M:%S.%fZ", "%Y-%m-%dT%H:%M:%SZ"):
        try:
            when = datetime.strptime(text, form).replace(tzinfo=timezone.utc)
        except ValueError:
            continue
        return int(when.timestamp()) * 1_000_000_000 + when.microsecond * 1000
    raise ValueError(text)


def _look_ahead(path: Path) -> float:
    if not path.is_file():
        return LOOK_AHEAD_DEFAULT
    from p3dx_hil.config.file import load_yaml

    value = load_yaml(path).get("look_ahead", LOOK_AHEAD_DEFAULT)  # a mapping, or one ConfigError line
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise InputError(f"{path}: look_ahead: found {value!r}, expected a number of metres")
    return float(value)


# --- rosbags ----------------------------------------------------------------------------------------------


def _rosbags() -> Any:
    try:
        import rosbags
    except ImportError as exc:
        from p3dx_hil.config.file import MissingExtra

        raise MissingExtra(f"the rosbags library is not installed: pip install 'p3dx-hil[bags]' ({exc})") from exc
    return rosbags


def ros2_type(type_name: str) -> str:
    """ROS 2's name of a ROS 1 type: pkg/msg/Type."""
    package, name = type_name.split("/")
    return f"{package}/msg/{name}"


def typestore(ros2: bool) -> Any:
    """rosbags' message types of ROS 1 Noetic (tf2_msgs/TFMessage added, checked against ROS 1's md5) or ROS 2 Humble."""
    _rosbags()
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if ros2:
        return get_typestore(Stores.ROS2_HUMBLE)
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(TF_MESSAGE_TEXT, "tf2_msgs/msg/TFMessage"))
    md5 = store.generate_msgdef("tf2_msgs/msg/TFMessage")[1]
    if md5 != TF_MESSAGE_MD5:  # rosbag play's /tf subscribers would refuse it
        raise RuntimeError(f"tf2_msgs/TFMessage made here has md5 {md5}, ROS 1's is {TF_MESSAGE_MD5}")
    return store


def build(store: Any, type_name: str, data: dict[str, Any]) -> Any:
    """rosbags' message `type_name` (pkg/msg/Type) from `data`; fields it leaves out are zero, empty."""
    from rosbags.typesys.base import Nodetype

    _, defs = store.fielddefs[type_name]
    known = {name for name, _ in defs}
    extra = set(data) - known - {"seq"}  # ROS 2's Header has no seq
    if extra:
        raise KeyError(f"{type_name} has no field {sorted(extra)[0]!r}")
    values = {}
    for name, (node, detail) in defs:
        value = data.get(name)
        if node == Nodetype.NAME:
            if detail == "builtin_interfaces/msg/Time":
                ns = int(value or 0)
                values[name] = store.types[detail](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            else:
                values[name] = build(store, detail, value or {})
        elif node == Nodetype.BASE:
            kind = detail[0]
            values[name] = value if value is not None else ("" if kind == "string" else False if kind == "bool" else 0)
        else:  # ARRAY, SEQUENCE: ((node, detail), length)
            (sub_node, sub_detail), length = detail
            items = list(value) if value is not None else []
            if sub_node == Nodetype.NAME:
                values[name] = [build(store, sub_detail, v) for v in items]
            elif sub_detail[0] == "string":
                values[name] = items
            else:
                values[name] = np.array(items or [0] * (length if node == Nodetype.ARRAY else 0), dtype=sub_detail[0])
    return store.types[type_name](**values)


def ros2_data(message: Message) -> tuple[str, dict[str, Any]]:
    """A message's ROS 2 type and fields: the same but for /rosout's Log (rcl_interfaces' fields and levels)."""
    if message.topic.type == "rosgraph_msgs/Log":
        d = message.data
        return "rcl_interfaces/msg/Log", {"stamp": d["header"]["stamp"], "level": ROS2_LOG_LEVELS[d["level"]],
                                          **{k: d[k] for k in ("name", "msg", "file", "function", "line")}}
    return ros2_type(message.topic.type), message.data


def write_bag(record: RunRecord, out: Path) -> int:
    """The ROS 1 bag (v2.0, uncompressed); returns the messages written."""
    _rosbags()
    from rosbags.rosbag1 import Writer

    store = typestore(ros2=False)
    with Writer(out) as writer:
        connections = {t.name: writer.add_connection(t.name, ros2_type(t.type), typestore=store,
                                                     callerid="/p3dx_hil", latching=1 if t.latched else None)
                       for t in record.topics()}
        messages = record.messages()
        for m in messages:
            msg = build(store, ros2_type(m.topic.type), m.data)
            writer.write(connections[m.topic.name], int(m.stamp), store.serialize_ros1(msg, ros2_type(m.topic.type)))
    return len(messages)


def write_rosbag2(record: RunRecord, out: Path) -> int:
    """The ROS 2 bag (a folder: metadata.yaml and an MCAP file), /tf_static transient local as tf2's."""
    _rosbags()
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore(ros2=True)
    never = QosTime(0x7FFFFFFF, 0xFFFFFFFF)

    def qos(latched: bool) -> list[Qos]:
        durability = QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE
        return [Qos(QosHistory.KEEP_LAST, 1 if latched else 100, QosReliability.RELIABLE, durability, never, never,
                    QosLiveliness.AUTOMATIC, never, False)]

    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {}
        for t in record.topics():
            type_name = "rcl_interfaces/msg/Log" if t.type == "rosgraph_msgs/Log" else ros2_type(t.type)
            connections[t.name] = writer.add_connection(t.name, type_name, typestore=store, offered_qos_profiles=qos(t.latched))
        messages = record.messages()
        for m in messages:
            type_name, data = ros2_data(m)
            writer.write(connections[m.topic.name], int(m.stamp), store.serialize_cdr(build(store, type_name, data), type_name))
    return len(messages)


__all__ = ["RunRecord", "Stamp", "read_run", "write_bag", "write_rosbag2"]
