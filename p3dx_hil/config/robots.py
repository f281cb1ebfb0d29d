"""The `robots` section of a run config: one entry per robot (how to reach it, where it starts in the world,
where it sits in the formation), each checked on its own and against the others; or, instead, a `formation`
block naming a shape (`controllers.scenarios.shape_scenario`) from which the robots follow."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

from controllers.scenarios import (
    MAX_SHAPE_ROBOTS,
    RANGE_PER_SPACING,
    SHAPE_SPACING,
    SHAPES,
    Scenario,
    ShapeError,
    shape_scenario,
)
from drivers.sip import BAUD_CODES
from p3dx_hil.config.file import Section, choices_text

BAUDS = tuple(sorted(BAUD_CODES))  # the P3-DX host rates
SUBCLASSES = ("p3dx", "p3dx-sh")
EMBEDDED = "embedded"  # a port naming an emulated robot the runner starts itself
AUTO = "auto"
_NAME = re.compile(r"[A-Za-z0-9_-]+")
_URL = re.compile(r"([a-z][a-z0-9+.-]*)://(\S*)")
_HOST_PORT = re.compile(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d{1,5})")
_WINDOWS_PORT = re.compile(r"COM\d+")
PORT_TEXT = "a device path (/dev/ttyUSB0, a pty path), a URL (socket://host:port) or 'embedded'"


@dataclass(frozen=True)
class RobotEntry:
    """One robot: how to reach it, where it starts in the world, where it sits in the formation."""

    name: str
    port: str
    baud: int | str = 9600  # or "auto": try every P3-DX rate before the handshake
    hostbaud: bool = True  # switch a serial link to 38400 baud after connecting (as ARIA does)
    sonar: bool = False  # keep the sonar on (the run does not read it; off, a SIP is half as long)
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x m, y m, theta rad in the world
    offset: tuple[float, float] = (0.0, 0.0)  # delta_i in the formation, m
    pinned: bool = False  # b_i = 1: this robot is given the reference
    subclass: str | None = None  # the model the robot must report (ARIA's subclass; YAML also `subtype`)
    simulator: bool | None = None  # None ("auto"): a simulator if it says so (MobileSim/AMRISim, serial SIM)

    @property
    def embedded(self) -> bool:
        return self.port == EMBEDDED


@dataclass(frozen=True)
class ShapeSpec:
    """A `formation` block: the shape's scenario and how its robots are reached."""

    scenario: Scenario
    port: str  # `embedded`, or `socket://host:P`: robot i on P + i

    def robots(self, heading: float) -> tuple[RobotEntry, ...]:
        """r0..r{N-1} at the scenario's offsets and starts, each facing `heading` (rad)."""
        formation, url = self.scenario.formation, _URL.fullmatch(self.port)
        host_port = _HOST_PORT.fullmatch(url.group(2)) if url else None
        return tuple(
            RobotEntry(
                name=f"r{i}",
                port=EMBEDDED if host_port is None else f"socket://{host_port.group(1)}:{int(host_port.group(2)) + i}",
                start_pose=(start[0], start[1], heading),
                offset=formation.offsets[i],
                pinned=formation.pinning[i] > 0,
            )
            for i, start in enumerate(self.scenario.starts)
        )


FORMATION_PORT_TEXT = "'embedded', or socket://host:port (robot i on port + i: MobileSim/AMRISim's robots)"


def parse_shape(top: Section, safety_distance: float) -> ShapeSpec | None:
    """The `formation` block ({shape, robots, spacing, range, port}), or None if the config lists its robots."""
    if not top.has("formation"):
        return None
    s = top.section("formation")
    shape = s.string("shape", choices=SHAPES)
    size = s.integer("robots", lo=2, hi=MAX_SHAPE_ROBOTS)
    spacing = s.number("spacing", SHAPE_SPACING, lo=0.0, lo_open=True)
    if spacing < safety_distance:
        raise s.error("spacing", spacing, f"a spacing >= safety_distance {safety_distance:g} m (neighbours sit "
                                          "spacing apart)")
    comm_range = s.number("range", RANGE_PER_SPACING * spacing, lo=0.0, lo_open=True)
    port = s.string("port", EMBEDDED)
    url = _URL.fullmatch(port)
    host_port = _HOST_PORT.fullmatch(url.group(2)) if url and url.group(1) == "socket" else None
    if port != EMBEDDED and (host_port is None or not 1 <= int(host_port.group(2)) <= 65536 - size):
        raise s.error("port", port, FORMATION_PORT_TEXT + f", the last port <= 65535 for {size} robots")
    s.done()
    try:
        scenario = shape_scenario(shape, size, spacing, comm_range)
    except ShapeError as exc:
        raise s.error(exc.key, exc.found, exc.allowed) from None
    return ShapeSpec(scenario, port)


def parse_robots(top: Section, safety_distance: float) -> tuple[RobotEntry, ...]:
    """The robots of the `robots` list or of the `formation` block (one of the two)."""
    if top.has("formation"):
        if top.has("robots"):
            raise top.error("robots", "a robots list beside a formation block", "a formation or a robots list, not both")
        spec = parse_shape(top, safety_distance)
        assert spec is not None
        _, p0, _ = spec.scenario.reference().at(0.0)
        return spec.robots(round(math.atan2(float(p0[1]), float(p0[0])), 6))  # facing where the reference goes
    robots: list[RobotEntry] = []
    sections = top.sections("robots")
    for s in sections:
        robot = parse_robot(s)
        for other in robots:
            if robot.name == other.name:
                raise s.error("name", robot.name, "a name no other robot uses")
            if robot.port == other.port and not robot.embedded:
                raise s.error("port", robot.port, f"a port no other robot uses (robot {other.name!r} has it)")
            if math.dist(robot.offset, other.offset) < safety_distance:
                raise s.error(
                    "offset", list(robot.offset),
                    f"an offset at least safety_distance {safety_distance:g} m from {other.name!r}'s",
                )
            if math.dist(robot.start_pose[:2], other.start_pose[:2]) < safety_distance:
                raise s.error(
                    "start_pose", list(robot.start_pose),
                    f"a start at least safety_distance {safety_distance:g} m from {other.name!r}'s",
                )
        robots.append(robot)
    if not any(r.pinned for r in robots):
        raise top.error("robots", "no robot pinned", "at least one robot with pinned: true (it gets the reference)")
    return tuple(robots)


def parse_robot(s: Section) -> RobotEntry:
    d = RobotEntry("", "")
    name = s.string("name")
    if not _NAME.fullmatch(name):
        raise s.error("name", name, "letters, digits, '_' or '-' (it names CSV columns and MCAP topics)")
    port = s.string("port")
    if not valid_port(port):
        raise s.error("port", port, PORT_TEXT)
    robot = RobotEntry(
        name=name,
        port=port,
        baud=choice(s, "baud", d.baud, ("auto", *BAUDS)),
        hostbaud=s.boolean("hostbaud", d.hostbaud),
        sonar=s.boolean("sonar", d.sonar),
        start_pose=triple(s.vector("start_pose", 3)),
        offset=pair(s.vector("offset", 2)),
        pinned=s.boolean("pinned", d.pinned),
        subclass=_subclass(s),
        simulator=auto_or_bool(s, "simulator"),
    )
    s.done()
    return robot


def _subclass(s: Section) -> str | None:
    """`subclass` (ARIA's word), or `subtype` as configs written before it say; not both."""
    given = [key for key in ("subclass", "subtype") if s.raw(key, None) is not None]
    if len(given) > 1:
        raise s.error("subtype", s.raw("subtype"), "no subtype beside subclass (two names for one field)")
    return s.string(given[0], choices=SUBCLASSES) if given else None


def valid_port(port: str) -> bool:
    """Well formed as one of the strings pyserial's serial_for_url or our runner accepts (not that it exists)."""
    if port == EMBEDDED or _WINDOWS_PORT.fullmatch(port):
        return True
    url = _URL.fullmatch(port)
    if url is None:
        return port.startswith("/") and port.strip() == port and len(port) > 1 and "://" not in port
    scheme, rest = url.groups()
    if scheme != "socket":
        return True
    host_port = _HOST_PORT.fullmatch(rest)
    return host_port is not None and 1 <= int(host_port.group(2)) <= 65535


def auto_or_bool(s: Section, name: str) -> bool | None:
    """`auto` (None: ask the robot), true or false."""
    value = s.raw(name, AUTO)
    if value == AUTO and not isinstance(value, bool):
        return None
    if not isinstance(value, bool):
        raise s.error(name, value, f"{AUTO}, true or false")
    return value


def choice(s: Section, name: str, default: int | str, options: Sequence[int | str]) -> int | str:
    value = s.raw(name, default)
    if isinstance(value, bool) or value not in options:
        raise s.error(name, value, choices_text([str(o) for o in options]))
    return value


def triple(v: tuple[float, ...]) -> tuple[float, float, float]:
    return (v[0], v[1], v[2])


def pair(v: tuple[float, ...]) -> tuple[float, float]:
    return (v[0], v[1])
