"""Pose regulation for an episode's reset: one robot at a time driven to its start, turn-go-turn.

Turn to face the goal, drive to it along the straight line (steering on the bearing), turn to the goal's
heading. Turn-go-turn, not a smooth posture law (Aicardi et al.'s polar one curves), because its path is the
straight segment from where the robot stands to its goal: what `homing_order` checks against the other
robots, and what the safety supervisor then sees. Slow and bounded (`HomingGains`); the driver's clamp
bounds every command anyway.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controllers.deployment import ControlStep
from controllers.graph import Array

Pose = tuple[float, float, float]


@dataclass(frozen=True)
class HomingGains:
    """How a robot is driven to its start, and when it is there."""

    speed: float = 0.2  # m/s, the cruise speed on the line
    turn_rate: float = 0.4  # rad/s, the largest turn rate
    position_tolerance: float = 0.05  # m: there when this close to the start,
    heading_tolerance: float = math.radians(5)  # rad, and heading this close to its heading
    k_position: float = 1.0  # 1/s: v = k d near the goal (slows from the cruise speed in the last speed/k m)
    k_heading: float = 1.5  # 1/s: omega = k (heading error); low enough for AMRISim's ~0.3 s of lag and dead time
    aligned: float = 0.3  # rad: the robot drives only while facing the goal within this, so the path stays straight

    @property
    def arrive(self) -> float:
        """m: translation ends this close to the goal (a fifth of the tolerance: the rest is room for the
        odometry's drift from the floor over the drive and the next episode)."""
        return self.position_tolerance / 5

    def budget(self, pose: Pose, goal: Pose) -> float:
        """s a robot gets to reach `goal` from `pose`: twice turn-go-turn's time at full rates, plus 10 s."""
        dx, dy = goal[0] - pose[0], goal[1] - pose[1]
        bearing = math.atan2(dy, dx) if math.hypot(dx, dy) > self.arrive else pose[2]
        turns = abs(_wrap(bearing - pose[2])) + abs(_wrap(goal[2] - bearing))
        return 2 * (math.hypot(dx, dy) / self.speed + turns / self.turn_rate) + 10.0

    def reached(self, pose: Pose, goal: Pose) -> bool:
        return (math.hypot(goal[0] - pose[0], goal[1] - pose[1]) <= self.position_tolerance
                and abs(_wrap(goal[2] - pose[2])) <= self.heading_tolerance)


GAINS = HomingGains()  # the defaults


def _wrap(angle: float) -> float:
    return math.remainder(angle, math.tau)


def turn_go_turn(pose: Pose, goal: Pose, gains: HomingGains, arrived: bool) -> tuple[float, float]:
    """`(v, omega)` towards `goal`: facing it, then along the line, then (`arrived`) turning on the spot to its
    heading."""
    dx, dy = goal[0] - pose[0], goal[1] - pose[1]
    if arrived:
        error = _wrap(goal[2] - pose[2])
        return 0.0, float(np.clip(gains.k_heading * error, -gains.turn_rate, gains.turn_rate))
    off = _wrap(math.atan2(dy, dx) - pose[2])
    omega = float(np.clip(gains.k_heading * off, -gains.turn_rate, gains.turn_rate))
    if abs(off) > gains.aligned:
        return 0.0, omega
    return min(gains.speed, gains.k_position * math.hypot(dx, dy)) * math.cos(off), omega


class Homing:
    """A `Control` for the run loop: the `active` robot (an index, or None) driven to its goal, every other
    robot told to stand. Latches each robot's arrival (within `arrive` of its goal) until it strays past the
    position tolerance, so that the final turn does not chase the noise of a goal it stands on."""

    def __init__(self, goals: Sequence[Pose], gains: HomingGains) -> None:
        self.goals: list[Pose] = [(float(g[0]), float(g[1]), float(g[2])) for g in goals]
        self.gains = gains
        self.active: int | None = None
        self._arrived: set[int] = set()

    def step(self, t: float, poses: Array, velocities: Array) -> ControlStep:
        n = len(self.goals)
        v, omega = np.zeros(n), np.zeros(n)
        i = self.active
        if i is not None:
            pose, goal = (float(poses[i][0]), float(poses[i][1]), float(poses[i][2])), self.goals[i]
            distance = math.hypot(goal[0] - pose[0], goal[1] - pose[1])
            if distance <= self.gains.arrive:
                self._arrived.add(i)
            elif distance > self.gains.position_tolerance:
                self._arrived.discard(i)
            v[i], omega[i] = turn_go_turn(pose, goal, self.gains, i in self._arrived)
        return ControlStep(v=v, omega=omega)


def approach(a: Sequence[float], b: Sequence[float], p: Sequence[float]) -> float:
    """m the segment from `a` to `b` comes to the point `p`; infinite if its nearest point is `a` (a robot
    driving it only moves away from `p`, which the supervisor's guard lets it do from any distance it allows)."""
    ab, ap = np.subtract(b[:2], a[:2]), np.subtract(p[:2], a[:2])
    length2 = float(ab @ ab)
    s = 0.0 if length2 == 0 else float(np.clip((ap @ ab) / length2, 0.0, 1.0))
    return float(np.linalg.norm(ap - s * ab)) if s > 0 else math.inf


@dataclass(frozen=True)
class Blocked:
    """Why no order works: each robot of `cycle` must be driven before the next, and the last before the first.
    Of the cycle's conflicts the tightest: robot `robot`'s path comes `gap` m from robot `by` at `at` (where `by`
    stands, or its goal once driven)."""

    robot: int
    by: int
    at: tuple[float, float]
    gap: float
    cycle: tuple[int, ...] = ()


def homing_order(poses: Sequence[Sequence[float]], goals: Sequence[Sequence[float]], clear: float) -> list[int] | Blocked:
    """An order in which to drive the robots one at a time, each along the straight line from where it stands
    to its goal, so that no path comes within `clear` m of another robot (where it stands then: at its goal
    if driven already, else where it stood; see `approach`), or the `Blocked` naming a cycle of robots that
    no order can break.

    Whether robot i may go depends on each other robot j alone (j still standing, or at its goal), so the
    conflicts are precedences: i's path near where j stands puts j before i, near j's goal puts i before j
    (both: a cycle of two). An order exists iff these precedences have no cycle; the one returned is the
    lexicographically first, the first an exhaustive search through the permutations would find (the config's
    order when it works). O(N^2) checks."""
    n = len(poses)
    stands = [(float(p[0]), float(p[1])) for p in poses]
    ends = [(float(g[0]), float(g[1])) for g in goals]
    after: list[dict[int, Blocked]] = [{} for _ in range(n)]  # after[u][v]: u must go before v, and why
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            for at, first, then in ((stands[j], j, i), (ends[j], i, j)):
                gap = approach(poses[i], goals[i], at)
                why = after[first].get(then)
                if gap < clear and (why is None or gap < why.gap):
                    after[first][then] = Blocked(i, j, at, gap)
    waiting = [0] * n
    for successors in after:
        for v in successors:
            waiting[v] += 1
    ready = [i for i in range(n) if not waiting[i]]
    heapq.heapify(ready)
    order: list[int] = []
    while ready:  # Kahn's topological sort, the lowest ready robot first
        u = heapq.heappop(ready)
        order.append(u)
        for v in after[u]:
            waiting[v] -= 1
            if not waiting[v]:
                heapq.heappush(ready, v)
    if len(order) == n:
        return order
    return _cycle(after, set(range(n)) - set(order))


def _cycle(after: list[dict[int, Blocked]], stuck: set[int]) -> Blocked:
    """A cycle among the robots the sort could not place (each waits on another of them): walked back from the
    lowest, each step to the lowest robot that must go before; its tightest conflict, the cycle in driving order."""
    before = {v: sorted(u for u in stuck if v in after[u]) for v in stuck}
    walk, v = [], min(stuck)
    while v not in walk:
        walk.append(v)
        v = before[v][0]
    loop = walk[walk.index(v):][::-1]  # each before the next
    start = loop.index(min(loop))
    loop = loop[start:] + loop[:start]
    tightest = min((after[u][w] for u, w in zip(loop, loop[1:] + loop[:1], strict=True)),
                   key=lambda b: (b.gap, b.robot, b.by))
    return Blocked(tightest.robot, tightest.by, tightest.at, tightest.gap, tuple(loop))
