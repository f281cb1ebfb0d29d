"""The run config: one YAML file, checked whole before any robot moves.

`load_run_config(path, controllers)` reads and validates; `default_config(controllers)` is the packaged
two-robot experiment on embedded emulated robots. `RunConfig.to_dict()` is the effective config in the
same schema (what a run folder's `config.yaml` holds; it loads back to an equal RunConfig).
Whether a port exists is the link layer's business; here a port only has to be well formed.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from controllers.deployment import SETTLE_STEP
from drivers.robot import V_LIMIT, W_LIMIT
from mock_robot.response import RESPONSE_PROFILES
from p3dx_hil.config.file import ConfigError, Section, load_yaml
from p3dx_hil.config.robots import (
    AUTO,
    BAUDS,
    EMBEDDED,
    PORT_TEXT,
    SUBCLASSES,
    RobotEntry,
    auto_or_bool,
    parse_robots,
    valid_port,
)

CYCLES = ("sip", "timer")  # `cycle`: each robot's command on its own SIP, or all on the loop's timer
PACKAGED_DEFAULT = "two_robot_embedded.yaml"


@dataclass(frozen=True)
class Limits:
    """The clamp every command passes through: |v| <= v_max, |omega| <= w_max (no config may raise them
    above the driver's V_LIMIT, W_LIMIT)."""

    v_max: float = V_LIMIT  # m/s
    w_max: float = W_LIMIT  # rad/s


@dataclass(frozen=True)
class FilterConfig:
    """Noise model of the odometry Kalman filter (measurement std devs) and its innovation gate: the
    defaults of the filter too (`p3dx_hil.core.estimation.FilterNoise`)."""

    position_std: float = 0.01  # m
    heading_std: float = 0.02  # rad
    velocity_std: float = 0.02  # m/s
    turn_rate_std: float = 0.01  # rad/s, the wheel-speed turn rate's
    gate: float = 5.0  # Mahalanobis distance beyond which a SIP is rejected as an odometry jump


@dataclass(frozen=True)
class SafetyConfig:
    """What a robot's own SIPs may report that stops the run (the supervisor's checks)."""

    stop_on_stall: bool = True  # the SIP's stall bits (a blocked wheel; MobileSim: hit a wall) stop the run
    battery_floor: float = 11.0  # V: a battery below this stops the run (0 turns the check off)
    battery_warn: float = 11.5  # V: below this the dashboard warns
    max_jump: float = 0.5  # m: odometry moving this much farther between two SIPs than the clamp allows is a link fault


@dataclass(frozen=True)
class EmulatorConfig:
    """Imperfections of the embedded emulated robots (unused for real or MobileSim robots)."""

    encoder_noise_std: float = 0.0  # relative std dev of each wheel's encoder increment
    slip: float = 0.0  # relative std dev of each wheel's ground travel against its rotation, in [0, 1)
    seed: int = 0
    # how the drive answers a command (mock_robot.response): amrisim, a ~0.2 s lag as the vendor's
    # simulator has, unless a run asks for the zero-lag ideal (a controller looks better on it than it is)
    response: str = "amrisim"
    dead_time_ms: int | None = None  # override of the profile's dead time (lag sweeps)


@dataclass(frozen=True)
class RecordConfig:
    out_dir: Path = Path("runs")
    mcap: bool = True
    capture: bool | None = None  # raw wire capture per link; None ("auto"): every robot that is not embedded

    def captures(self, robot: RobotEntry) -> bool:
        """Whether `robot`'s link is captured: real robots and simulators by default (their sessions cannot
        be re-run), embedded emulators only when asked (their config and seed reproduce them exactly)."""
        return (not robot.embedded) if self.capture is None else self.capture


@dataclass(frozen=True)
class AgentsConfig:
    """`p3dx-hil agent`: one agent per robot, each on its own laptop, the agents talking over Zenoh."""

    key_prefix: str = "p3dx/formation"  # Zenoh key under which every agent publishes (one per formation)
    peer_timeout: float = 0.5  # s without a message from a peer's agent before this one stops its robot
    start_timeout: float = 30.0  # s to wait for every other agent before the run starts
    endpoints: tuple[tuple[str, str], ...] = ()  # (robot, Zenoh endpoint its agent listens on)


@dataclass(frozen=True)
class RunConfig:
    """A checked run config: the controller, the robots and how the loop, the clamp, the supervisor, the
    emulated robots, the records and the agents are set (`load_run_config`, `default_config`)."""

    source: str  # the file it came from (not a key of the file)
    controller: str  # name of a shipped pretrained actor, or the path of a trained .npz
    robots: tuple[RobotEntry, ...]
    steps: int = 500
    rate_hz: float = 10.0
    look_ahead: float = 0.3  # m, the controlled point ahead of the axle centre (l of eq. 22)
    dead_time: float | None = None  # s from a command to the robot acting on it; None: identified online
    settle_step: int = SETTLE_STEP  # summary statistics "after step N": the formation has formed by then
    safety_distance: float = 0.6  # m between centres: a pair that would come closer than this, even halted now, stops the run
    stale_after: float = 0.5  # s without a good SIP before a link counts as stale
    # when `run` computes each robot's command: on that robot's SIP ("sip": from its fresh pose, as ARIA's
    # chained cycle) or every robot's at the tick's start ("timer": poses up to a SIP cycle old)
    cycle: str = "sip"
    limits: Limits = Limits()
    filter: FilterConfig = FilterConfig()
    safety: SafetyConfig = SafetyConfig()
    emulator: EmulatorConfig = EmulatorConfig()
    record: RecordConfig = RecordConfig()
    agents: AgentsConfig = AgentsConfig()

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    def to_dict(self) -> dict[str, Any]:
        """The effective config in the file schema (YAML-safe: lists, not tuples)."""
        data = asdict(self)
        del data["source"]
        data["dead_time"] = AUTO if self.dead_time is None else self.dead_time
        data["record"]["out_dir"] = str(self.record.out_dir)
        data["record"]["capture"] = AUTO if self.record.capture is None else self.record.capture
        data["agents"]["endpoints"] = dict(self.agents.endpoints)
        data["robots"] = [  # popped and put back: robots read best last
            {**r, "start_pose": list(r["start_pose"]), "offset": list(r["offset"])} for r in data.pop("robots")
        ]
        for robot in data["robots"]:
            if robot["subclass"] is None:
                del robot["subclass"]
            robot["simulator"] = AUTO if robot["simulator"] is None else robot["simulator"]
        if data["emulator"]["dead_time_ms"] is None:
            del data["emulator"]["dead_time_ms"]
        return data


def load_run_config(path: str | Path, controllers: Sequence[str] | None = None) -> RunConfig:
    """Read and check a run config; `controllers` lists the pretrained actors (None: any name)."""
    return parse_run_config(load_yaml(path), str(path), controllers)


def default_config(controllers: Sequence[str] | None = None) -> RunConfig:
    """The two-robot 1 m experiment on two embedded robots, shipped as package data."""
    resource = resources.files("p3dx_hil") / "configs" / PACKAGED_DEFAULT
    with resources.as_file(resource) as path:
        return load_run_config(path, controllers)


def _controller(top: Section, source: str, shipped: Sequence[str] | None) -> str:
    """A shipped actor's name, or a `.npz` written by `p3dx-hil train` (relative to the config's folder)."""
    allowed = ("one of " + ", ".join(shipped) + ", " if shipped else "a pretrained actor's name, ") + \
        "or the path of a trained .npz"
    value = top.string("controller")
    if value.endswith(".npz"):
        path = Path(value).expanduser()
        path = path if path.is_absolute() else Path(source).parent / path
        if not path.is_file():
            raise top.error("controller", value, f"{allowed} (no file at {path})")
        return str(path)
    if not value or (shipped is not None and value not in shipped):
        raise top.error("controller", value, allowed)
    return value


def parse_run_config(data: dict[str, Any], source: str, controllers: Sequence[str] | None = None) -> RunConfig:
    top = Section(data, source)
    defaults = RunConfig(source, "", ())
    controller = _controller(top, source, controllers)
    steps = top.integer("steps", defaults.steps, lo=1)
    rate_hz = top.number("rate_hz", defaults.rate_hz, lo=0.0, hi=50.0, lo_open=True)
    look_ahead = top.number("look_ahead", defaults.look_ahead, lo=0.05, hi=1.5)
    dead_time = _dead_time(top)
    settle_step = top.integer("settle_step", defaults.settle_step, lo=0)
    safety_distance = top.number("safety_distance", defaults.safety_distance, lo=0.0, lo_open=True)
    # a 10 Hz SIP stream is never younger than 0.1 s; the firmware watchdog stops the wheels after 2 s
    stale_after = top.number("stale_after", defaults.stale_after, lo=0.1, hi=2.0, lo_open=True)
    cycle = top.string("cycle", defaults.cycle, choices=CYCLES)
    limits = _limits(top.section("limits", {}))
    filter_ = _filter(top.section("filter", {}))
    safety = _safety(top.section("safety", {}))
    robots = parse_robots(top, safety_distance)
    emulator = _emulator(top.section("emulator", {}))
    record = _record(top.section("record", {}))
    agents = _agents(top.section("agents", {}), [r.name for r in robots])
    top.done()
    if controllers is not None or controller.endswith(".npz"):  # an actor to deploy (a replay's config names none)
        _same_team(top, controller, len(robots))
    return RunConfig(
        source=source,
        controller=controller,
        robots=robots,
        steps=steps,
        rate_hz=rate_hz,
        look_ahead=look_ahead,
        dead_time=dead_time,
        settle_step=settle_step,
        safety_distance=safety_distance,
        stale_after=stale_after,
        cycle=cycle,
        limits=limits,
        filter=filter_,
        safety=safety,
        emulator=emulator,
        record=record,
        agents=agents,
    )


def _same_team(top: Section, controller: str, robots: int) -> None:
    """The actor's scenario (its offsets, graph and reference) is for as many robots as the config drives."""
    from controllers.pretrained import load_pretrained

    scenario = load_pretrained(controller).scenario
    if scenario.size != robots:
        raise top.error("controller", controller,
                        f"an actor for the {robots} robots under robots (its scenario {scenario.name} has {scenario.size})")


def _dead_time(top: Section) -> float | None:
    """`auto` (identified online from the robot's answers) or a fixed number of seconds in [0, 0.5]."""
    value = top.raw("dead_time", AUTO)
    if value == AUTO:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 0.5:
        raise top.error("dead_time", value, "auto, or a number of seconds in [0, 0.5]")
    return float(value)


def _limits(s: Section) -> Limits:
    d = Limits()
    limits = Limits(
        v_max=s.number("v_max", d.v_max, lo=0.0, hi=V_LIMIT, lo_open=True),
        w_max=s.number("w_max", d.w_max, lo=0.0, hi=W_LIMIT, lo_open=True),
    )
    s.done()
    return limits


def _filter(s: Section) -> FilterConfig:
    d = FilterConfig()
    positive: dict[str, Any] = {"lo": 0.0, "lo_open": True}
    config = FilterConfig(
        position_std=s.number("position_std", d.position_std, **positive),
        heading_std=s.number("heading_std", d.heading_std, **positive),
        velocity_std=s.number("velocity_std", d.velocity_std, **positive),
        turn_rate_std=s.number("turn_rate_std", d.turn_rate_std, **positive),
        gate=s.number("gate", d.gate, **positive),
    )
    s.done()
    return config


def _safety(s: Section) -> SafetyConfig:
    d = SafetyConfig()
    floor = s.number("battery_floor", d.battery_floor, lo=0.0, hi=15.0)
    config = SafetyConfig(
        stop_on_stall=s.boolean("stop_on_stall", d.stop_on_stall),
        battery_floor=floor,
        battery_warn=s.number("battery_warn", max(d.battery_warn, floor), lo=floor, hi=15.0),
        max_jump=s.number("max_jump", d.max_jump, lo=0.0, hi=10.0, lo_open=True),
    )
    s.done()
    return config


def _emulator(s: Section) -> EmulatorConfig:
    d = EmulatorConfig()
    slip = s.number("slip", d.slip, lo=0.0)
    if slip >= 1.0:
        raise s.error("slip", slip, "a relative std dev in [0, 1)")
    config = EmulatorConfig(
        encoder_noise_std=s.number("encoder_noise_std", d.encoder_noise_std, lo=0.0),
        slip=slip,
        seed=s.integer("seed", d.seed, lo=0),
        response=s.string("response", d.response, choices=sorted(RESPONSE_PROFILES)),
        dead_time_ms=s.integer("dead_time_ms", lo=0, hi=1000) if s.has("dead_time_ms") else None,
    )
    s.done()
    return config


def _record(s: Section) -> RecordConfig:
    d = RecordConfig()
    out_dir = s.string("out_dir", str(d.out_dir))
    if not out_dir.strip():
        raise s.error("out_dir", out_dir, "a folder path")
    config = RecordConfig(out_dir=Path(out_dir), mcap=s.boolean("mcap", d.mcap), capture=auto_or_bool(s, "capture"))
    s.done()
    return config


ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/\[?[\w.:-]+\]?:\d{1,5}$")


def _agents(s: Section, names: Sequence[str]) -> AgentsConfig:
    d = AgentsConfig()
    prefix = s.string("key_prefix", d.key_prefix)
    if not re.fullmatch(r"[\w-]+(/[\w-]+)*", prefix):
        raise s.error("key_prefix", prefix, "a Zenoh key of words joined by / (no wildcards)")
    peer_timeout = s.number("peer_timeout", d.peer_timeout, lo=0.0, hi=5.0, lo_open=True)
    start_timeout = s.number("start_timeout", d.start_timeout, lo=0.0, lo_open=True)
    endpoints = s.section("endpoints", {})
    pairs = []
    for name in endpoints.data:
        if name not in names:
            raise endpoints.error(name, endpoints.data[name], "an endpoint of a robot of this config (" + ", ".join(names) + ")")
        value = endpoints.string(name)
        if not ENDPOINT.match(value):
            raise endpoints.error(name, value, "a Zenoh endpoint like tcp/192.168.1.12:7447")
        pairs.append((name, value))
    endpoints.done()
    s.done()
    return AgentsConfig(prefix, peer_timeout, start_timeout, tuple(pairs))


__all__ = [
    "AUTO", "BAUDS", "EMBEDDED", "PORT_TEXT", "SUBCLASSES", "AgentsConfig", "ConfigError", "EmulatorConfig",
    "FilterConfig", "Limits", "RecordConfig", "RobotEntry", "RunConfig", "SafetyConfig",
    "default_config", "load_run_config", "parse_run_config", "valid_port",
]
