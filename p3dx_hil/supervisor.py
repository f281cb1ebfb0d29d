"""The safety supervisor: decides when a run must stop, and stops every robot, once, for good.

Every way out of a run goes through `Supervisor.halt`: it closes each robot's driver (VEL 0, RVEL 0,
ENABLE 0, CLOSE) at once, so the stop lands within the cycle that detected the cause. The stop is
latched: a halted supervisor never lets a command through again; only a new run moves robots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations
from typing import Protocol, Sequence


class Stoppable(Protocol):
    """What the supervisor needs of a robot driver."""

    def close(self) -> None: ...


@dataclass(frozen=True)
class Check:
    """One robot's view for the safety checks of a tick."""

    name: str
    x: float
    y: float
    stale: bool
    fault: str | None


class Supervisor:
    """Holds the safety invariants of a run; `halt` is idempotent and never raises."""

    def __init__(self, robots: Sequence[Stoppable], safety_distance: float) -> None:
        self.robots = list(robots)
        self.safety_distance = safety_distance
        self.reason: str | None = None

    @property
    def halted(self) -> bool:
        return self.reason is not None

    def check(self, views: Sequence[Check], v: Sequence[float], omega: Sequence[float]) -> str | None:
        """The reason this tick must stop the run, or None: a link fault or stale link, a robot
        closer than the safety distance to another, or a controller output that is not finite."""
        for view in views:
            if view.fault:
                return f"link fault on {view.name}: {view.fault}"
            if view.stale:
                return f"stale link on {view.name}: no good SIP in time"
        for a, b in combinations(views, 2):
            distance = math.hypot(a.x - b.x, a.y - b.y)
            if distance < self.safety_distance:
                return f"{a.name} and {b.name} {distance:.3f} m apart, closer than the safety distance {self.safety_distance:g} m"
        for view, vi, wi in zip(views, v, omega):
            if not (math.isfinite(vi) and math.isfinite(wi)):
                return f"controller gave a non-finite command for {view.name} (v={vi}, omega={wi})"
        return None

    def halt(self, reason: str) -> None:
        """Stop every robot now (the first reason is kept); safe to call on any path, repeatedly."""
        if self.reason is None:
            self.reason = reason
        for robot in self.robots:
            try:
                robot.close()
            except Exception:  # noqa: BLE001 - one robot's dead link must not keep the others moving
                pass
