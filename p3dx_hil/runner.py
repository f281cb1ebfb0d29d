"""The fixed-rate run loop of the formation experiment.

Each tick: latest SIP of every robot -> odometry filter -> the consensus controller (e_i, the learned
policy, eq. 22) -> the supervisor's checks -> the driver's clamp -> VEL/RVEL out; then one frozen
snapshot goes to the telemetry and the recorder. On a `SimClock` (`fast`) the loop sleeps on the
simulated clock, which steps the embedded emulators, so the whole chain runs in lock-step.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

import numpy as np

from drivers.clock import Clock
from drivers.errors import LinkError, LinkFault
from drivers.link import is_url
from drivers.odometry import FilteredState, FilterNoise, OdometryFilter
from drivers.robot import P3dx
from p3dx_hil.recording import RunRecorder
from p3dx_hil.runconfig import RunConfig
from p3dx_hil.snapshot import LINK_STATES, RobotSnapshot, TickSnapshot, separation_measures
from p3dx_hil.supervisor import Check, Supervisor


class Terminated(Exception):
    """SIGTERM arrived (raised in the main thread by the signal handler)."""


class Control(Protocol):
    """The controller as the loop sees it (`controllers.deployment.FormationController`)."""

    def step(self, t: float, poses: np.ndarray, velocities: np.ndarray) -> Any: ...


class Display(Protocol):
    def update(self, tick: TickSnapshot) -> None: ...

    def close(self, final: TickSnapshot | None) -> None: ...


@dataclass
class RunResult:
    """How a run ended and where its records are."""

    stop_reason: str
    steps: int
    summary: dict[str, Any]
    run_dir: Path
    last_tick: TickSnapshot | None = None
    completed: bool = False
    halted_at: float | None = None  # clock time at which every robot was sent its stop


@dataclass
class _Robot:
    name: str
    driver: P3dx
    filter: OdometryFilter
    seq: int = -1
    state: FilteredState | None = None
    v_cmd: float = 0.0
    omega_cmd: float = 0.0


def filter_noise(config: RunConfig) -> FilterNoise:
    f = config.filter
    return FilterNoise(position=f.position_std, heading=f.heading_std, velocity=f.velocity_std,
                       turn_rate=f.heading_std, gate=f.gate)


class Experiment:
    """One run: robots already connected, a controller, a clock, a recorder and a display."""

    def __init__(
        self,
        config: RunConfig,
        drivers: Sequence[P3dx],
        controller: Control,
        clock: Clock,
        recorder: RunRecorder,
        display: Display | None = None,
        phase_of: Callable[[float], str] = lambda t: "",
    ) -> None:
        self.config, self.controller, self.clock = config, controller, clock
        self.recorder, self.display, self.phase_of = recorder, display, phase_of
        noise = filter_noise(config)
        self.robots = [_Robot(rc.name, d, OdometryFilter(noise)) for rc, d in zip(config.robots, drivers)]
        decels = [d.config.trans_decel / 1000.0 for d in drivers if d.config is not None and d.config.trans_decel]
        self.supervisor = Supervisor(drivers, config.safety_distance, min(decels, default=0.3), config.dt)
        self.offsets = [rc.offset for rc in config.robots]
        self.deadline_misses = 0
        self.min_separation = math.inf
        self.last_tick: TickSnapshot | None = None
        self.step = 0
        self._t0 = 0.0

    # -- the loop ---------------------------------------------------------------------------------

    def run(self) -> RunResult:
        """Run to the configured number of steps or to the first stop; always halts every robot."""
        reason = "completed"
        try:
            self._wait_first_sips()
            self._t0 = self.clock.now()
            deadline = self._t0
            for k in range(1, self.config.steps + 1):
                self.step = k
                reason_now = self._tick(k)
                if reason_now:
                    reason = reason_now
                    break
                deadline += self.config.dt
                deadline = self._sleep_until(deadline)
        except KeyboardInterrupt:
            reason = "interrupted (Ctrl-C)"
            raise
        except Terminated:
            reason = "terminated (SIGTERM)"
            raise
        except BaseException as exc:  # noqa: BLE001 - every way out stops the robots first
            reason = f"exception: {type(exc).__name__}: {exc}"
            raise
        finally:
            self.supervisor.halt(reason, self.clock.now())
            why = self.supervisor.reason or reason  # the first cause wins over how the loop ended
            final = self._final_tick(why)
            summary = self.recorder.finish(why)
            if self.display is not None:
                self.display.close(final)
            self.result = RunResult(
                stop_reason=why,
                steps=self.step,
                summary=summary,
                run_dir=self.recorder.out_dir,
                last_tick=final,
                completed=reason == "completed",
                halted_at=self.supervisor.halted_at,
            )
        return self.result

    def _t(self) -> float:
        return max(self.clock.now() - self._t0, 0.0) if self._t0 else 0.0

    def _sleep_until(self, deadline: float) -> float:
        now = self.clock.now()
        if now > deadline:
            # a missed deadline: count it and re-anchor rather than firing a burst of late ticks
            self.deadline_misses += 1
            self.recorder.event(self._t(), "deadline", f"tick {self.step} ended {now - deadline:.4f} s late")
            return now
        self.clock.sleep(deadline - now)
        return deadline

    def _wait_first_sips(self, timeout: float = 2.0) -> None:
        """Every filter starts from a real SIP, not from a guess."""
        end = self.clock.now() + timeout
        while True:
            self._read_all()
            if all(r.state is not None for r in self.robots):
                return
            missing = [r.name for r in self.robots if r.state is None]
            if self.clock.now() >= end:
                raise LinkFault(f"no SIP from {', '.join(missing)} within {timeout:g} s of connecting")
            self.clock.sleep(0.01)

    def _read_all(self) -> None:
        for robot in self.robots:
            driver = robot.driver
            if not driver.threaded:
                driver.poll()
            sample = driver.latest
            if sample is not None and sample.seq != robot.seq:
                robot.seq = sample.seq
                robot.state = robot.filter.update(sample.odometry, sample.received_at)
                if not robot.state.accepted:
                    self.recorder.event(self._t(), "gate", f"{robot.name}: odometry jump rejected")

    def _tick(self, k: int) -> str | None:
        self._read_all()
        now = self.clock.now()
        t = (k - 1) * self.config.dt if self.clock.simulated else now - self._t0
        states = [r.filter.predict(now) for r in self.robots]  # every filter has a SIP: _wait_first_sips
        poses = np.array([[s.x, s.y, s.theta] for s in states])
        velocities = np.array([[s.v, s.omega] for s in states])
        control = self.controller.step(t, poses, velocities)
        v, omega = np.asarray(control.v, float), np.asarray(control.omega, float)
        health = [r.driver.health for r in self.robots]
        views = [
            Check(r.name, s.x, s.y, r.driver.stale, h.fault, s.v * math.cos(s.theta), s.v * math.sin(s.theta))
            for r, s, h in zip(self.robots, states, health)
        ]
        reason = self.supervisor.check(views, v.tolist(), omega.tolist())
        if reason:
            self.supervisor.halt(reason, now)
        else:
            for robot, vi, wi in zip(self.robots, v, omega):
                robot.v_cmd, robot.omega_cmd = robot.driver.set_velocity(float(vi), float(wi))
        tick = self._snapshot(k, t, states, control, health, reason)
        self.recorder.record(tick)
        if self.display is not None:
            self.display.update(tick)
        self.last_tick = tick
        return reason

    # -- snapshots --------------------------------------------------------------------------------

    def _snapshot(self, k, t, states, control, health, reason) -> TickSnapshot:
        positions = [(s.x, s.y) for s in states]
        measures = separation_measures(positions, self.offsets, _pairs(getattr(control, "adjacency", None)))
        self.min_separation = min(self.min_separation, measures.min_separation)
        errors = np.asarray(getattr(control, "errors", np.zeros((len(states), 4))))
        robots = []
        for i, (robot, s, h) in enumerate(zip(self.robots, states, health)):
            sample = robot.driver.latest
            sip = sample.sip if sample is not None else None
            robots.append(
                RobotSnapshot(
                    name=robot.name, x=s.x, y=s.y, theta=s.theta, v=s.v, omega=s.omega,
                    v_cmd=robot.v_cmd if not reason else 0.0,
                    omega_cmd=robot.omega_cmd if not reason else 0.0,
                    battery_v=sip.battery_volts if sip else math.nan,
                    motors_enabled=bool(sip and sip.motors_enabled),
                    sip_rate_hz=h.sip_rate_hz, sips_received=h.sips, checksum_errors=h.checksum_errors,
                    dropped_bytes=h.dropped_bytes, sip_age_s=h.last_sip_age,
                    e_norm=float(np.linalg.norm(errors[i])) if errors.size else 0.0,
                    link=_link_state(h.state),
                )
            )
        ref = getattr(control, "reference", None)
        q0 = tuple(float(c) for c in np.asarray(ref[0]).reshape(-1)[:2]) if ref is not None else (math.nan, math.nan)
        return TickSnapshot(
            step=k, steps_total=self.config.steps, t=t, robots=tuple(robots), reference=q0,
            phase=self.phase_of(t), separation=measures.separation, min_separation=measures.min_separation,
            separation_error=measures.separation_error, min_separation_so_far=self.min_separation,
            deadline_misses=self.deadline_misses, stop_reason=reason,
        )

    def _final_tick(self, reason: str) -> TickSnapshot | None:
        last = self.last_tick
        if last is None:
            return None
        robots = tuple(
            RobotSnapshot(**{**r.__dict__, "v_cmd": 0.0, "omega_cmd": 0.0, "link": "closed"}) for r in last.robots
        )
        return TickSnapshot(**{**last.__dict__, "robots": robots, "stop_reason": reason})


def _link_state(state: str) -> str:
    return state if state in LINK_STATES else "ok"  # "connecting" is over once the loop runs


def _pairs(adjacency: Any) -> list[tuple[int, int]] | None:
    if adjacency is None:
        return None
    a = np.asarray(adjacency)
    pairs = [(i, j) for i in range(len(a)) for j in range(i + 1, len(a)) if a[i, j]]
    return pairs or None


# -- one whole run: emulators, drivers, controller, recorder, display --------------------------


def build_controller(config: RunConfig) -> tuple[Control, Callable[[float], str]]:
    """The deployed consensus controller of the config's pretrained actor, with the run's own formation."""
    from controllers.deployment import FormationController
    from controllers.formation import Formation
    from controllers.pretrained import load_pretrained

    actor = load_pretrained(config.controller)
    scenario = actor.scenario
    formation = Formation(
        offsets=tuple(tuple(r.offset) for r in config.robots),
        pinning=tuple(1.0 if r.pinned else 0.0 for r in config.robots),
        comm_range=scenario.formation.comm_range,
    )
    reference = scenario.reference()
    controller = FormationController(formation, reference, actor.policy(), lookahead=config.look_ahead, dt=config.dt)
    return controller, reference.phase


def preflight(config: RunConfig) -> None:
    """Refuse a device path that does not exist before any robot is touched."""
    for i, rc in enumerate(config.robots):
        if not rc.embedded and not is_url(rc.port) and not os.path.exists(rc.port):
            raise LinkError(f"{config.source}: robots[{i}].port: no such port {rc.port} "
                            "(is the robot's USB-serial adapter plugged in? see `p3dx-hil ports`)")


def connect_robots(config: RunConfig, urls: dict[str, str], clock: Clock, recorder: RunRecorder) -> list[P3dx]:
    """Connect every robot of the config in order; on any failure close those already connected."""
    drivers: list[P3dx] = []
    try:
        for rc in config.robots:
            driver = P3dx(
                urls.get(rc.name, rc.port), baud=rc.baud, clock=clock, v_max=config.limits.v_max,
                w_max=config.limits.w_max, stale_after=config.stale_after, hostbaud=rc.hostbaud,
                threaded=not clock.simulated, start_pose=rc.start_pose, subclass=rc.subtype,
            )
            drivers.append(driver)
            identity = driver.connect()
            recorder.event(0.0, "connect", f"{rc.name}: {identity.name} ({identity.robot_class} {identity.subclass}) on {driver.url}")
    except BaseException:
        for driver in drivers:
            driver.close()
        raise
    return drivers


def run_experiment(
    config: RunConfig,
    *,
    clock: Clock,
    run_dir: Path,
    display: Display | None = None,
    controller: Control | None = None,
    faults: dict[str, Any] | None = None,
    on_start: Callable[[Experiment], None] | None = None,
) -> tuple[RunResult, Any]:
    """Start the embedded robots, connect all robots, run, and take everything down on every path.

    Returns the result and the embedded fleet (already stopped; tests read its firmware logs).
    """
    from p3dx_hil.embedded import start_embedded

    preflight(config)
    phase_of: Callable[[float], str] = lambda t: ""
    if controller is None:
        controller, phase_of = build_controller(config)
    names = [r.name for r in config.robots]
    with RunRecorder(run_dir, config.to_dict(), names, source=config.source, mcap=config.record.mcap) as recorder:
        fleet = start_embedded(config, clock, faults)
        try:
            drivers = connect_robots(config, {n: r.url for n, r in fleet.robots.items()}, clock, recorder)
            experiment = Experiment(config, drivers, controller, clock, recorder, display, phase_of)
            if on_start is not None:
                on_start(experiment)
            result = experiment.run()
        finally:
            fleet.stop()
    return result, fleet
