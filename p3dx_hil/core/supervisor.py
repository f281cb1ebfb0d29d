"""The safety supervisor: decides when a run must stop (a typed `Stop`), and stops every robot, once, for good.

Every way out of a run goes through `Supervisor.halt`: it closes each robot's driver (VEL 0, RVEL 0,
ENABLE 0, CLOSE) at once, so the stop lands within the cycle that detected the cause. The stop is
latched: a halted supervisor never lets a command through again; only a new run moves robots.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache
from itertools import combinations
from typing import Protocol

import numpy as np

from p3dx_hil.core.stops import SAFETY_DISTANCE, TEAM_STOPS, Stop, StopKind, kind_of, lost_of


class Stoppable(Protocol):
    """What the supervisor needs of a robot driver."""

    def halt(self) -> None: ...  # send the stop at once (VEL 0, RVEL 0, ENABLE 0, CLOSE); latched

    def close(self) -> None: ...  # then let the robot read it and release the port

    def pause(self) -> bool: ...  # an episode's stop: VEL 0, RVEL 0, ENABLE 0 on the open link, until resumed

    @property
    def stop_report(self) -> str | None: ...  # after close: what the robot showed of the stop, one line


@dataclass(frozen=True)
class Check:
    """One robot's view for the safety checks of a tick (world frame, m and m/s)."""

    name: str
    x: float
    y: float
    stale: bool
    fault: str | None
    vx: float = 0.0
    vy: float = 0.0
    stopped: str | None = None  # another laptop's agent: why it stopped its robot (then all stop; a `Stop` says its
    # kind and the agents it lost)
    peer: bool = False  # a robot heard through its agent's messages: stale, its agent is lost
    stale_why: str = "no good SIP in time"
    # what the robot's own latest SIP says (a peer's are its agent's business)
    stall_bits: int = 0  # `StandardSip.wheel_stall`: bit 0 the left wheel, bit 8 the right
    battery_v: float = math.nan
    moved: float = 0.0  # m the odometry moved between the last two SIPs seen,
    moved_dt: float = 0.0  # in this many seconds


SCREEN_FROM = 6  # robots from which numpy clears the pairs far apart before the exact check (`_pairs_near`)
PAIR_MARGIN_M = 1e-6  # m: a pair numpy puts this close to the limit is looked at in Python all the same


@lru_cache(maxsize=8)
def _upper_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows of every pair (i < j) of n, in `combinations` order."""
    return np.triu_indices(n, 1)


def _wheels(bits: int) -> str:
    return {0x0001: "left wheel", 0x0100: "right wheel"}.get(bits, "both wheels")


class Supervisor:
    """Holds the safety invariants of a run; `halt` is idempotent and never raises."""

    def __init__(
        self, robots: Sequence[Stoppable], safety_distance: float, decel: float = 0.3, cycle: float = 0.1, *,
        stop_on_stall: bool = False, battery_floor: float = 0.0, v_max: float = 0.4, max_jump: float = math.inf,
        on_event: Callable[[str, str], None] | None = None,
    ) -> None:
        """`decel` (m/s^2) is how hard a halted robot brakes (the firmware's TransDecel) and `cycle`
        the latency of a stop; together they say how much closer two robots get after a halt.
        A robot's SIPs stop the run when they report a stalled wheel (`stop_on_stall`), a battery
        below `battery_floor` volts, or odometry that moved more than `max_jump` metres farther
        between two SIPs than `v_max` (the clamp) allows: that is the link lying, not the robot moving.
        `on_event(kind, message)` hears what each robot showed of its stop once its port is closed."""
        self.robots = list(robots)
        self.safety_distance = safety_distance
        self.decel, self.cycle = decel, cycle
        self.stop_on_stall, self.battery_floor = stop_on_stall, battery_floor
        self.v_max, self.max_jump = v_max, max_jump
        self.on_event = on_event
        self.reason: str | None = None
        self.paused: str | None = None  # why the episode's robots were paused (`pause`), not halted
        self.halted_at: float | None = None
        self._reported: set[int] = set()  # robots whose stop report went to `on_event`

    @property
    def halted(self) -> bool:
        return self.reason is not None

    def pause(self, reason: str, now: float | None = None) -> None:
        """Stop every robot for this episode only (VEL 0, RVEL 0, ENABLE 0, the links kept): a learning session's
        episode that ended on the safety distance. The robots stay stopped until the session's next episode
        resumes them, placed; a later `halt` still stops them for good. Never raises."""
        if self.reason is None and self.paused is None:
            self.paused, self.halted_at = reason, now
        for robot in self.robots:
            try:
                robot.pause()
            except Exception:  # one robot's dead link must not keep the others moving
                pass

    def check(self, views: Sequence[Check], v: Sequence[float], omega: Sequence[float]) -> Stop | None:
        """The reason this tick must stop the run, or None: a link fault or stale link, what a robot's
        SIPs report (a stall, a low battery, an impossible jump), two robots
        that would end up closer than the safety distance even if halted now (their closing speed
        times one cycle plus its braking distance), or a controller output that is not finite."""
        for view in views:
            if view.stopped:  # the team's kinds of stop pass on as such: every agent ends its episode alike
                cause = kind_of(view.stopped) or StopKind.OTHER
                team = cause in TEAM_STOPS
                return Stop(f"{view.name}'s agent stopped: {view.stopped}", cause if team else StopKind.PEER_STOPPED,
                            [view.name], lost=lost_of(view.stopped))
            if view.fault:
                return Stop(f"link fault on {view.name}: {view.fault}", StopKind.LINK_FAULT, [view.name])
            if view.stale:
                return Stop(f"stale link on {view.name}: {view.stale_why}", StopKind.STALE_LINK, [view.name],
                            lost=[view.name] if view.peer else ())
            if self.stop_on_stall and view.stall_bits:
                bits = view.stall_bits
                return Stop(f"stall on {view.name}: {_wheels(bits)} stalled (SIP stall bits 0x{bits:04X})", StopKind.STALL,
                            [view.name])
            if view.battery_v < self.battery_floor:  # NaN (no SIP battery) compares False
                floor = self.battery_floor
                return Stop(f"battery low on {view.name}: {view.battery_v:.1f} V, below the floor of {floor:g} V",
                            StopKind.BATTERY, [view.name])
            excess = view.moved - self.v_max * view.moved_dt
            if excess > self.max_jump:
                return Stop(f"impossible motion on {view.name}: its odometry moved {view.moved:.2f} m in "
                            f"{view.moved_dt:.2f} s, {excess:.2f} m more than the clamp allows (a link fault, not a pose)",
                            StopKind.IMPOSSIBLE_MOTION, [view.name])
        for a, b in self._pairs_near(views):
            distance = math.hypot(a.x - b.x, a.y - b.y)
            closing = 0.0
            if distance > 0:
                closing = -((a.x - b.x) * (a.vx - b.vx) + (a.y - b.y) * (a.vy - b.vy)) / distance
            reach = max(closing, 0.0) * self.cycle + max(closing, 0.0) ** 2 / (2 * self.decel)
            if distance - reach < self.safety_distance:
                return Stop(
                    f"{a.name} and {b.name} {distance:.3f} m apart closing at {max(closing, 0.0):.2f} m/s: "
                    f"{SAFETY_DISTANCE} {self.safety_distance:g} m",
                    StopKind.SAFETY_DISTANCE, [a.name, b.name])
        for view, vi, wi in zip(views, v, omega, strict=True):
            if not (math.isfinite(vi) and math.isfinite(wi)):
                return Stop(f"controller gave a non-finite command for {view.name} (v={vi}, omega={wi})",
                            StopKind.NON_FINITE, [view.name])
        return None

    def _pairs_near(self, views: Sequence[Check]) -> Iterator[tuple[Check, Check]]:
        """The pairs `check` must look at closely, in `combinations` order: all of them for a few robots; for
        more, only those numpy does not clear at once (every pair's distance less its reach at least
        PAIR_MARGIN_M over the safety distance). The checks run at every robot's turn: 120 pairs at 16 robots
        in Python each time were a fifth of a turn."""
        if len(views) < SCREEN_FROM:
            yield from combinations(views, 2)
            return
        i, j = _upper_pairs(len(views))
        state = np.array([(v.x, v.y, v.vx, v.vy) for v in views], dtype=float)
        d = state[i] - state[j]
        with np.errstate(invalid="ignore", divide="ignore"):
            distance = np.hypot(d[:, 0], d[:, 1])
            closing = np.maximum(-(d[:, 0] * d[:, 2] + d[:, 1] * d[:, 3]) / distance, 0.0)
            closing = np.where(distance > 0, closing, 0.0)
            reach = closing * self.cycle + closing**2 / (2 * self.decel)
            near = ~(distance - reach >= self.safety_distance + PAIR_MARGIN_M)  # NaN: looked at closely
        for k in np.flatnonzero(near):
            yield views[i[k]], views[j[k]]

    def halt(self, reason: str, now: float | None = None, close: bool = True) -> None:
        """Stop every robot now (the first reason is kept); safe to call on any path, repeatedly.

        Every robot is sent its stop before any port is closed, so no robot waits for another's
        goodbye: all stops leave within the same cycle. `close=False` leaves the ports open (to tell
        other agents first); a later `halt` closes them.
        """
        if self.reason is None:
            self.reason, self.halted_at = reason, now
        for step in ("halt", "close") if close else ("halt",):
            for robot in self.robots:
                try:
                    getattr(robot, step)()
                except Exception:  # one robot's dead link must not keep the others moving
                    pass
                report = getattr(robot, "stop_report", None) if step == "close" else None
                if report and self.on_event is not None and id(robot) not in self._reported:
                    self._reported.add(id(robot))
                    self.on_event("stop", report)
