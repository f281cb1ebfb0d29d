"""RosAria's private parameters, with its defaults, read and checked before the robot is opened.

A value of the wrong type or out of range is refused in one line (`InputError`: exit 2), where RosAria
would read a default in silence; RosAria's own "unset" values (TicksMM or RevCount <= 0, DriftFactor
-99999) still mean "the robot's own", so a launch file written for RosAria runs unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from drivers.errors import InputError
from drivers.sip import BAUD_CODES

DRIFT_UNSET = -99999  # RosAria's "not given" for DriftFactor (0 and negatives are valid drift factors)
IGNORED = ("debug_aria", "aria_log_filename", "publish_aria_lasers")  # ARIA's own: nothing here reads them

Getter = Callable[[str, Any], Any]  # rospy.get_param's shape: (private name, default) -> value


@dataclass(frozen=True)
class NodeParams:
    """The node's private parameters (`~name`), defaults as RosAria's."""

    port: str = "/dev/ttyUSB0"
    baud: int = 0  # 0: the robot's default (9600, then HOSTBAUD 38400 on a serial line, as ARIA)
    odom_frame: str = "odom"
    base_link_frame: str = "base_link"
    bumpers_frame: str = "bumpers"
    sonar_frame: str = "sonar"
    cmd_vel_timeout: float = 0.6  # s without cmd_vel: command zero; <= 0 disables the watchdog (RosAria)
    ticks_mm: int | None = None  # None: the robot's own
    drift_factor: int | None = None
    rev_count: int | None = None

    @classmethod
    def read(cls, get: Getter) -> NodeParams:
        """Every parameter through `get` (e.g. `lambda n, d: rospy.get_param("~" + n, d)`), checked."""
        d = cls()
        return cls(
            port=_text(get, "port", d.port),
            baud=_baud(get("baud", d.baud)),
            odom_frame=_text(get, "odom_frame", d.odom_frame),
            base_link_frame=_text(get, "base_link_frame", d.base_link_frame),
            bumpers_frame=_text(get, "bumpers_frame", d.bumpers_frame),
            sonar_frame=_text(get, "sonar_frame", d.sonar_frame),
            cmd_vel_timeout=_seconds(get("cmd_vel_timeout", d.cmd_vel_timeout)),
            ticks_mm=_positive(get, "TicksMM"),
            drift_factor=_drift(get("DriftFactor", DRIFT_UNSET)),
            rev_count=_positive(get, "RevCount"),
        )

    @property
    def watchdog(self) -> float | None:
        """The cmd_vel timeout in force (None: off)."""
        return self.cmd_vel_timeout if self.cmd_vel_timeout > 0 else None


def _bad(name: str, value: Any, allowed: str) -> InputError:
    return InputError(f"parameter ~{name}: found {value!r}, allowed {allowed}")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _text(get: Getter, name: str, default: str) -> str:
    value = get(name, default)
    if not isinstance(value, str) or not value.strip():
        raise _bad(name, value, "a non-empty string")
    return value.strip()


def _baud(value: Any) -> int:
    if not _is_int(value) or (value != 0 and value not in BAUD_CODES):
        raise _bad("baud", value, f"0 (the robot's default) or one of {', '.join(map(str, sorted(BAUD_CODES)))}")
    return int(value)


def _seconds(value: Any) -> float:
    if not (_is_int(value) or isinstance(value, float)) or not math.isfinite(value):
        raise _bad("cmd_vel_timeout", value, "a number of seconds (<= 0 turns the watchdog off)")
    return float(value)


def _positive(get: Getter, name: str) -> int | None:
    value = get(name, -1)
    if not _is_int(value) or value > 0xFFFF:
        raise _bad(name, value, "an integer up to 65535 (<= 0: the robot's own)")
    return int(value) if value > 0 else None


def _drift(value: Any) -> int | None:
    if not _is_int(value) or (value != DRIFT_UNSET and not -0x7FFF <= value <= 0x7FFF):
        raise _bad("DriftFactor", value, f"an integer in [-32767, 32767] ({DRIFT_UNSET}: the robot's own)")
    return None if value == DRIFT_UNSET else int(value)
