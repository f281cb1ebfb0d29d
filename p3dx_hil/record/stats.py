"""summary.json's statistics, folded tick by tick: separation error overall, by phase, settled and
over the last steps; heading from the path; odometry drift; each robot's link."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from controllers.deployment import LAST_STEPS, SETTLE_STEP
from drivers.geometry import wrap_angle
from drivers.health import LinkState
from p3dx_hil.core.snapshot import RobotSnapshot, TickSnapshot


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
    max_pose_age_s: float = 0.0  # the oldest pose a command came from (NaN until the first command: skipped)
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
        self.max_pose_age_s = max(self.max_pose_age_s, robot.pose_age_s)  # NaN compares False: kept out
        self.unhealthy_ticks += robot.link != LinkState.OK

    def as_dict(self) -> dict[str, Any]:
        return {
            "sips_received": self.sips_received,
            "mean_sip_rate_hz": self.sip_rate_sum / self.ticks if self.ticks else None,
            "checksum_errors": self.checksum_errors,
            "dropped_bytes": self.dropped_bytes,
            "max_sip_age_s": self.max_sip_age_s,
            "max_pose_age_s": self.max_pose_age_s,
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


PAIRS_UP_TO = 8  # robots: summary.json's per-pair errors (28 pairs); a larger team's pairs grow as N^2 a tick


class RunStats:
    """What summary.json reports, folded tick by tick (no tick is kept but the last 150 errors)."""

    def __init__(self, robot_names: Sequence[str], settle_step: int = SETTLE_STEP,
                 offsets: Sequence[Sequence[float]] | None = None) -> None:
        """`offsets` (each robot's delta_i): the separation error of every pair too, up to PAIRS_UP_TO robots."""
        self.settle_step = settle_step
        names = list(robot_names)
        self.pairs = [] if offsets is None or len(names) > PAIRS_UP_TO else [
            (i, j, f"{names[i]}-{names[j]}", math.dist(offsets[i], offsets[j]))
            for i in range(len(names)) for j in range(i + 1, len(names))]
        self.by_pair = {label: ErrorSeries(settle_step) for _, _, label, _ in self.pairs}
        self.true_by_pair = {label: ErrorSeries(settle_step) for _, _, label, _ in self.pairs}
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
        robots = tick.robots
        for i, j, label, wanted in self.pairs:
            a, b = robots[i], robots[j]
            self.by_pair[label].add(tick.step, tick.phase, abs(math.hypot(a.x - b.x, a.y - b.y) - wanted))
            self.true_by_pair[label].add(tick.step, tick.phase,
                                         abs(math.hypot(a.true_x - b.true_x, a.true_y - b.true_y) - wanted))

    def summary(self) -> dict[str, Any]:
        last = self.last
        by_robot = {r.name: r for r in last.robots} if last else {}
        drift = {name: {**s.as_dict(), "final_m": by_robot[name].drift} for name, s in self.drift.items() if s.ticks}
        return finite({
            "steps_done": last.step if last else 0,
            "steps_total": last.steps_total if last else None,
            "duration_s": last.t if last else 0.0,
            "separation_error": self.odometric.as_dict(),
            # the same from the simulators' true poses (null without one), and each odometry's drift from it
            "true_separation_error": self.true.as_dict() if self.true.overall.ticks else None,
            "odometry_drift": drift or None,
            "heading_from_path": {f"after_step_{self.settle_step}": self.heading.as_dict("deg")},
            # every pair's | |q_i - q_j| - |delta_i - delta_j| |, neighbours or not (teams up to PAIRS_UP_TO robots)
            "separation_error_by_pair": {k: v.as_dict() for k, v in self.by_pair.items()} or None,
            "true_separation_error_by_pair": ({k: v.as_dict() for k, v in self.true_by_pair.items()}
                                              if self.true.overall.ticks and self.pairs else None),
            "min_separation_m": self.min_separation,
            "final_separation_m": last.separation if last else None,
            "deadline_misses": last.deadline_misses if last else 0,
            "links": {name: s.as_dict() for name, s in self.links.items()},
        })



def finite(value: Any) -> Any:
    """JSON has no NaN or infinity: they become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value

