"""`run --ros`: the run loop's listener that publishes each tick and event on ROS 1 (`p3dx_hil.ros.formation`'s
topics), on the loop's thread, after the recorder: the run folder is written first and is the whole record.

Stamps are the tick's time: the ROS time at the first tick, less its t, plus each tick's t (so a `--fast`
run's stamps run ahead of the wall, as its ticks do).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import genpy
import rospy
from roslib.message import get_message_class

from p3dx_hil.core.snapshot import TickSnapshot
from p3dx_hil.ros.formation import FormationTopics, Message, Stamp, stamp_of

NODE_NAME = "p3dx_hil"


def build(type_name: str, data: dict[str, Any]) -> Any:
    """The genpy message of `type_name` with the fields of `data` (nested dicts, lists, `Stamp`s)."""
    cls = get_message_class(type_name)
    if cls is None:
        raise RuntimeError(f"no ROS 1 message {type_name} here (install its Debian package, python3-...-msgs)")
    msg = cls()
    _fill(msg, data)
    return msg


def _fill(msg: Any, data: dict[str, Any]) -> None:
    types = dict(zip(msg.__slots__, msg._slot_types, strict=True))
    for name, value in data.items():
        kind = types[name]
        if isinstance(value, Stamp):
            setattr(msg, name, genpy.Time(value // 1_000_000_000, value % 1_000_000_000))
        elif isinstance(value, dict):
            _fill(getattr(msg, name), value)
        elif kind.endswith("[]") and "/" in kind:
            setattr(msg, name, [build(kind[:-2], v) for v in value])
        else:
            setattr(msg, name, value)


class RosListener:
    """Publishes the run on the ROS master rospy was started for (`start_node` first)."""

    def __init__(self, robots: Sequence[str], look_ahead: float) -> None:
        self.topics = FormationTopics(robots, look_ahead)
        self._publishers = {t.name: rospy.Publisher(t.name, get_message_class(t.type), queue_size=100, latch=t.latched)
                            for t in self.topics.topics()}
        self._start_ns: int | None = None
        self.published = 0

    def _send(self, messages: Sequence[Message]) -> None:
        for m in messages:
            self._publishers[m.topic.name].publish(build(m.topic.type, m.data))
            self.published += 1

    def _start(self, t: float) -> int:
        if self._start_ns is None:
            self._start_ns = rospy.get_rostime().to_nsec() - round(t * 1e9)
            self._send([self.topics.static(stamp_of(self._start_ns, 0.0))])
        return self._start_ns

    def on_tick(self, tick: TickSnapshot) -> None:
        self._send(self.topics.tick(tick, stamp_of(self._start(tick.t), tick.t)))

    def on_event(self, t: float, kind: str, text: str) -> None:
        self._send([self.topics.event(kind, text, stamp_of(self._start(t), t))])

    def close(self, final: TickSnapshot | None, reason: str) -> None:
        """The stop, as events.log's last line (the final tick's poses are the last tick's: not sent twice)."""
        t = final.t if final is not None else 0.0
        self._send([self.topics.event("stop", reason, stamp_of(self._start(t), t))])


def start_node() -> None:
    """This process as the ROS node `/p3dx_hil` (rospy's signals off: the run's own stop the robots); no master
    is the CLI's one-line error."""
    import rosgraph

    from drivers.errors import LinkError

    master = rosgraph.get_master_uri()
    if not rosgraph.is_master_online(master):
        raise LinkError(f"no ROS master at {master}: start roscore, or set ROS_MASTER_URI")
    rospy.init_node(NODE_NAME, argv=["p3dx-hil"], disable_signals=True)
