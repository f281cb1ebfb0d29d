"""One whole run: the controller of the config, its robots connected (embedded ones started), the loop
(`p3dx_hil.core.loop`) run, and everything taken down on every path.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from controllers.deployment import Control
from drivers.capture import WireCapture, capturing
from drivers.clock import Clock
from drivers.errors import LinkError, P3dxError
from drivers.link import is_url, open_link
from drivers.robot import Opener, P3dx
from p3dx_hil.agents.protocol import WHOLE, AgentProtocol, Alone, Part
from p3dx_hil.config.run import RunConfig
from p3dx_hil.core.estimation import filter_noise
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.loop import Experiment, RunResult
from p3dx_hil.core.schedule import Schedule, schedule_for
from p3dx_hil.core.signals import Terminated, reason_of, uninterrupted
from p3dx_hil.core.stops import StopKind
from p3dx_hil.core.supervisor import Supervisor
from p3dx_hil.core.team import LocalRobot, Member, dead_time_estimator
from p3dx_hil.record.folder import RunRecorder
from p3dx_hil.record.unrecorded import UnrecordedRun

if TYPE_CHECKING:
    from p3dx_hil.compose.embedded import EmbeddedFleet

__all__ = [
    "Experiment",
    "Robots",
    "RunResult",
    "Terminated",
    "build_controller",
    "connect_robots",
    "filter_noise",
    "open_experiment",
    "open_robots",
    "policy_fingerprint",
    "preflight",
    "run_experiment",
]

WIRE_SUFFIX = ".wire.jsonl"  # <robot>.wire.jsonl: a link's raw bytes in the run folder


def build_controller(config: RunConfig) -> tuple[Control, Callable[[float], str]]:
    """The deployed consensus controller of the config's pretrained actor, with the run's own formation."""
    from controllers.deployment import FormationController
    from controllers.formation import Formation
    from controllers.pretrained import load_pretrained

    actor = load_pretrained(config.controller)
    scenario = actor.scenario
    formation = Formation(
        offsets=tuple(r.offset for r in config.robots),
        pinning=tuple(1.0 if r.pinned else 0.0 for r in config.robots),
        comm_range=scenario.formation.comm_range,
    )
    reference = scenario.reference()
    controller = FormationController(formation, reference, actor.policy(), lookahead=config.look_ahead, dt=config.dt)
    return controller, reference.phase


def policy_fingerprint(controller: Control) -> str:
    """What every agent of a formation must run alike: the shared gains and the look-ahead."""
    policy, lookahead = getattr(controller, "policy", None), getattr(controller, "lookahead", None)
    if policy is None:
        return ""
    return f"{policy.fingerprint} l={lookahead:g}"


def preflight(config: RunConfig, only: Sequence[str] | None = None) -> None:
    """Refuse a device path that does not exist before any robot is touched (of the robots in `only`:
    an agent's config names the other laptops' ports too)."""
    for i, rc in enumerate(config.robots):
        if only is not None and rc.name not in only:
            continue
        if not rc.embedded and not is_url(rc.port) and not os.path.exists(rc.port):
            raise LinkError(f"{config.source}: robots[{i}].port: no such port {rc.port} "
                            "(is the robot's USB-serial adapter plugged in? see `p3dx-hil ports`)")


def connect_robots(
    config: RunConfig, urls: dict[str, str], clock: Clock, say: Callable[[str], None], only: Sequence[str] | None = None,
    openers: dict[str, Opener] | None = None,
) -> list[P3dx]:
    """Connect every robot of the config (of those in `only`) in order; on any failure close those connected.
    `say` hears one line a robot connected; `openers` (by robot name) open a robot's link another way, e.g.
    captured (`drivers.capture.capturing`)."""
    drivers: list[P3dx] = []
    try:
        for i, rc in enumerate(config.robots):  # noqa: B007 - i names the failing robot in the except below
            if only is not None and rc.name not in only:
                continue
            driver = P3dx(
                urls.get(rc.name, rc.port), baud=rc.baud, clock=clock, v_max=config.limits.v_max,
                w_max=config.limits.w_max, stale_after=config.stale_after, hostbaud=rc.hostbaud, sonar=rc.sonar,
                start_pose=rc.start_pose, subclass=rc.subclass, name=rc.name,
                simulator=rc.simulator, opener=(openers or {}).get(rc.name, open_link),
            )
            drivers.append(driver)
            identity = driver.connect()
            say(f"{rc.name}: {identity.name} ({identity.robot_class} {identity.subclass}) on {driver.url}"
                + (f"; a simulator: placed at {list(rc.start_pose)}, true pose requested" if driver.simulator else ""))
    except BaseException as exc:
        with uninterrupted():  # every robot connected so far gets its stop before any port is closed
            Supervisor(drivers, config.safety_distance).halt("connect failed")
        if isinstance(exc, P3dxError):  # robot i's: say where in the config it is
            raise type(exc)(f"{config.source}: robots[{i}].port: {exc}") from exc
        raise
    return drivers


def capture_path(folder: Path, robot: str) -> Path:
    """Where a robot's new wire capture goes: `<robot>.wire.jsonl`, or for a later segment of the same session
    folder (a resumed learning session) `<robot>.<k>.wire.jsonl`, k = 2, 3, ...: a capture is never written over."""
    path, k = folder / f"{robot}{WIRE_SUFFIX}", 1
    while path.exists():
        k += 1
        path = folder / f"{robot}.{k}{WIRE_SUFFIX}"
    return path


def compose(config: RunConfig, drivers: Sequence[P3dx], controller: Control, clock: Clock,
            recorder: RunRecorder | UnrecordedRun,
            listeners: Sequence[Listener] = (), phase_of: Callable[[float], str] = lambda t: "", *,
            part: Part = WHOLE, captures: Sequence[WireCapture] = (),
            episode: int = 0, schedule: Schedule | None = None,
            episode_stops: frozenset[StopKind] = frozenset()) -> Experiment:
    """The loop of a run from the config's sections and the connected `drivers` (of the robots this process
    drives, `part`, in the config's order): each robot's filter and dead time, the agent protocol (of
    `episode`, in a learning session), the team in the config's order, the safety supervisor, the schedule
    (`schedule`, or the config's `cycle`)."""
    names = [rc.name for rc in config.robots]
    local_names = part.local(names)
    noise = filter_noise(config.filter)
    robots = [LocalRobot(name, d, noise, dead_time_estimator(d, config.dead_time, config.look_ahead),
                         config.dead_time is None)
              for name, d in zip(local_names, drivers, strict=True)]
    agents = Alone() if part.peers is None else AgentProtocol(
        part.peers, [n for n in names if n not in local_names], policy_fingerprint(controller), config.agents.peer_timeout,
        episode)
    members: dict[str, Member] = {r.name: r for r in robots}
    members.update({p.name: p for p in agents.peers})
    decels = [d.config.trans_decel / 1000.0 for d in drivers if d.config is not None and d.config.trans_decel]
    safety = config.safety
    experiment: Experiment | None = None

    def event(kind: str, message: str) -> None:  # a robot's stop report, at the run's time
        recorder.event(experiment._t() if experiment is not None else 0.0, kind, message)

    supervisor = Supervisor(drivers, config.safety_distance, min(decels, default=0.3), config.dt,
                            stop_on_stall=safety.stop_on_stall, battery_floor=safety.battery_floor,
                            v_max=config.limits.v_max, max_jump=safety.max_jump, on_event=event)
    experiment = Experiment(config, [members[n] for n in names], robots, agents, supervisor,
                            schedule or schedule_for(config.cycle), controller, clock, recorder, listeners, phase_of,
                            captures, episode_stops)
    return experiment


def _no_phase(t: float) -> str:
    return ""


@dataclass
class Robots:
    """The connected robots of a run or of a learning session: their drivers (in the config's order), the
    embedded fleet serving them, their wire captures, and what each said when it connected."""

    drivers: list[P3dx]
    fleet: EmbeddedFleet
    captures: dict[str, WireCapture] = field(default_factory=dict)
    connected: list[str] = field(default_factory=list)  # one line a robot, for the run's events.log


@contextmanager
def open_robots(config: RunConfig, *, clock: Clock, run_dir: str | Path, faults: dict[str, Any] | None = None,
                part: Part = WHOLE) -> Iterator[Robots]:
    """The config's robots (those this process drives, `part`) connected, the embedded ones started first; on the way out every
    robot halted (VEL 0, RVEL 0, ENABLE 0, CLOSE: a no-op for those a run halted already), the emulators
    taken down and the captures closed."""
    from p3dx_hil.compose.embedded import start_embedded

    fleet = start_embedded(config, clock, faults, only=part.robots)
    robots = Robots([], fleet)
    try:
        urls = {n: r.url for n, r in fleet.robots.items()}
        for rc in config.robots:
            if (part.robots is None or rc.name in part.robots) and config.record.captures(rc):
                Path(run_dir).mkdir(parents=True, exist_ok=True)
                robots.captures[rc.name] = WireCapture(capture_path(Path(run_dir), rc.name), clock, robot=rc.name,
                                                       url=urls.get(rc.name, rc.port))
        openers = {name: capturing(open_link, c) for name, c in robots.captures.items()}
        robots.drivers = connect_robots(config, urls, clock, robots.connected.append, only=part.robots, openers=openers)
        yield robots
    finally:
        with uninterrupted():
            Supervisor(robots.drivers, config.safety_distance).halt("closed")
        fleet.stop()
        for capture in robots.captures.values():
            capture.close()


@contextmanager
def open_experiment(
    config: RunConfig,
    *,
    clock: Clock,
    run_dir: str | Path,
    listeners: Sequence[Listener] = (),
    controller: Control | None = None,
    faults: dict[str, Any] | None = None,
    part: Part = WHOLE,
    episode: int = 0,
    robots: Robots | None = None,
    schedule: Schedule | None = None,
    episode_stops: frozenset[StopKind] = frozenset(),
    record: bool = True,
) -> Iterator[tuple[Experiment, EmbeddedFleet]]:
    """The run's loop, its robots connected (the embedded ones started), not yet started; on the way out,
    on every path, every robot stopped (`Experiment.close`, if the caller did not), the embedded robots
    and the captures taken down and the run folder closed.

    With `part` one agent's (other agents' robots beside its own): only its robots are started, connected and driven; the
    others' states come through the transport (of `episode`, in a learning session). `listeners` hear the
    run after its recorder (the telemetry, a sink of the caller's). `robots`: a session's robots, already
    connected (`open_robots`), which outlive this run unless it halts them. `schedule`: one decision a tick
    for a driver that gives the actions (the environment, the drive to the starts); default the config's.
    `record=False`: no run folder (`UnrecordedRun`: the same summary in memory, no file, no wire capture).
    """
    preflight(config, only=part.robots)
    run_dir = Path(run_dir)
    phase_of: Callable[[float], str] = _no_phase
    if controller is None:
        controller, phase_of = build_controller(config)
    names = [r.name for r in config.robots]
    if not record:
        config = replace(config, record=replace(config.record, capture=False))
    folder = RunRecorder(run_dir, config.to_dict(), names, source=config.source, mcap=config.record.mcap,
                         settle_step=config.settle_step) if record else \
        UnrecordedRun(names, source=config.source, out_dir=run_dir, settle_step=config.settle_step)
    with folder as recorder:
        given = nullcontext(robots) if robots is not None else open_robots(config, clock=clock, run_dir=run_dir,
                                                                           faults=faults, part=part)
        with given as team:
            for line in team.connected:
                recorder.event(0.0, "connect", line)
            experiment = compose(config, team.drivers, controller, clock, recorder, listeners, phase_of,
                                 part=part, captures=list(team.captures.values()), episode=episode,
                                 schedule=schedule, episode_stops=episode_stops)
            try:
                yield experiment, team.fleet
            except BaseException as exc:
                experiment.close(reason_of(exc))
                raise
            experiment.close("closed")  # a no-op after the loop's own close: its first reason stands


def run_experiment(
    config: RunConfig,
    *,
    clock: Clock,
    run_dir: str | Path,
    listeners: Sequence[Listener] = (),
    controller: Control | None = None,
    faults: dict[str, Any] | None = None,
    on_start: Callable[[Experiment], None] | None = None,
    part: Part = WHOLE,
) -> tuple[RunResult, EmbeddedFleet]:
    """Start the embedded robots, connect all robots, run, and take everything down on every path
    (`open_experiment`). Returns the result and the embedded fleet (already stopped; tests read its
    firmware logs)."""
    with open_experiment(config, clock=clock, run_dir=run_dir, listeners=listeners, controller=controller,
                         faults=faults, part=part) as (experiment, fleet):
        if on_start is not None:
            on_start(experiment)
        return experiment.run(), fleet
