"""What the run loop knows at the end of one 10 Hz tick, frozen, for telemetry and the recorder.

The loop builds one `TickSnapshot` per tick and hands the same object to every listener's `on_tick` (the
recorder's, the telemetry's, a caller's); none keeps a reference to live driver state, so rendering or
writing can never race with the loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, fields, replace
from itertools import combinations
from typing import Any

import numpy as np

from drivers.health import LinkState


@dataclass(frozen=True)
class RobotSnapshot:
    """One robot at the end of a tick: filtered world-frame state, the clamped command, link health."""

    name: str
    x: float  # m, world frame, filtered
    y: float  # m
    theta: float  # rad
    v: float  # m/s, filtered measured
    omega: float  # rad/s, filtered measured
    v_cmd: float  # m/s, after the clamp
    omega_cmd: float  # rad/s, after the clamp
    battery_v: float
    motors_enabled: bool
    sip_rate_hz: float
    sips_received: int
    checksum_errors: int
    dropped_bytes: int
    sip_age_s: float  # age of the last good SIP
    e_norm: float  # |e_i|, the local formation error
    dead_time: float = math.nan  # s from a command to the robot acting on it, as the deployment plans with
    link: LinkState = LinkState.OK
    pose_age_s: float = math.nan  # s: when its last command was computed, the age of the SIP it came from
    # a simulator's true pose (SIMSTAT, with the latest SIP) and the odometry's distance from it; NaN:
    # no truth (a real robot, a peer's robot)
    true_x: float = math.nan  # m, world frame
    true_y: float = math.nan
    true_theta: float = math.nan
    drift: float = math.nan  # m, |odometric position - true position| at the same SIP
    # the SIP the estimate took last (its number; the driver's stamp, clock seconds) and the filter's steps since
    # the previous tick's record (`p3dx_hil.core.tracking`): with the wire capture, what a replay redoes exactly.
    # -1, NaN and "": none (a peer's robot)
    sip_seq: int = -1
    sip_at: float = math.nan
    filter_steps: str = ""

    def with_command(self, v_cmd: float, omega_cmd: float, pose_age_s: float, e_norm: float) -> RobotSnapshot:
        """This record with the tick's command and |e_i|: `dataclasses.replace(self, v_cmd=..., omega_cmd=...,
        pose_age_s=..., e_norm=...)`, copied by its fields' dict (no field is derived from another), a tenth of
        replace's cost (each robot's, each tick)."""
        record = object.__new__(RobotSnapshot)
        record.__dict__.update(self.__dict__, v_cmd=v_cmd, omega_cmd=omega_cmd, pose_age_s=pose_age_s, e_norm=e_norm)
        return record


@dataclass(frozen=True)
class TickSnapshot:
    """The whole team at the end of tick `step` (1-based: the last tick of a full run has step == steps_total)."""

    step: int
    steps_total: int
    t: float  # s since the start of the run
    robots: tuple[RobotSnapshot, ...]
    reference: tuple[float, float]  # the leader's reference point q0(t), m
    phase: str  # which part of the reference, e.g. "straight" or "circle"
    separation: float  # |q_0 - q_1| (2 robots); min_separation otherwise
    min_separation: float  # smallest pairwise distance now
    separation_error: float  # max over neighbour pairs of | |q_i-q_j| - |delta_i-delta_j| |
    min_separation_so_far: float
    deadline_misses: int
    stop_reason: str | None = None
    path_heading: float = math.nan  # rad, the reference's direction of travel (headings are judged against it)
    true_separation: float = math.nan  # as separation, from the true poses; NaN unless every robot has one
    true_separation_error: float = math.nan  # as separation_error, from the true poses


ROBOT_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(RobotSnapshot) if f.name != "name")


@dataclass(frozen=True)
class SeparationMeasures:
    separation: float
    min_separation: float
    separation_error: float


def separation_measures(
    positions: Sequence[tuple[float, float]],
    offsets: Sequence[tuple[float, float]],
    neighbour_pairs: Iterable[tuple[int, int]] | None = None,
) -> SeparationMeasures:
    """The formation's spacing numbers for a TickSnapshot; neighbour pairs default to all pairs.

    With fewer than two robots there is no pair: separation and min_separation are infinite, error 0.
    """
    pairs = list(combinations(range(len(positions)), 2))
    distance = {(i, j): math.dist(positions[i], positions[j]) for i, j in pairs}
    wanted = {(i, j): math.dist(offsets[i], offsets[j]) for i, j in pairs}
    chosen = pairs if neighbour_pairs is None else [(min(p), max(p)) for p in neighbour_pairs]
    error = max((abs(distance[p] - wanted[p]) for p in chosen), default=0.0)
    minimum = min(distance.values(), default=math.inf)
    separation = distance[(0, 1)] if len(positions) == 2 else minimum
    return SeparationMeasures(separation, minimum, error)


class Snapshots:
    """Where a tick's snapshot is assembled from the tick as sensed, the commands it gave and why it stopped;
    it keeps what outlives a tick (the closest any two robots came)."""

    def __init__(self, offsets: Sequence[tuple[float, float]], steps_total: int, phase_of: Callable[[float], str]) -> None:
        self.offsets, self.steps_total, self.phase_of = list(offsets), steps_total, phase_of
        self.min_separation = math.inf

    def of(self, step: int, t: float, sensed: Sequence[RobotSnapshot], commanded: Sequence[RobotSnapshot],
           control: Any, reason: str | None, deadline_misses: int) -> TickSnapshot:
        """The tick's snapshot: its separations from the poses as sensed (true ones too, where every robot's
        truth is known), each robot's record with the tick's command (`commanded`), the reference."""
        pairs = _pairs(control.adjacency)
        measures = separation_measures([(r.x, r.y) for r in sensed], self.offsets, pairs)
        self.min_separation = min(self.min_separation, measures.min_separation)
        truths = [(r.true_x, r.true_y) for r in sensed]  # as sensed, with the row's poses
        true = None
        if all(math.isfinite(x) for x, _ in truths):  # every robot's truth: a local simulator's, a peer's message
            true = separation_measures(truths, self.offsets, pairs)
        ref = control.reference
        q0 = (float(ref[0][0]), float(ref[0][1])) if ref is not None else (math.nan, math.nan)
        p0 = np.asarray(ref[1]).reshape(-1)[:2].tolist() if ref is not None else None
        path_heading = math.atan2(p0[1], p0[0]) if p0 is not None and math.hypot(*p0) > 1e-6 else math.nan
        return TickSnapshot(
            step=step, steps_total=self.steps_total, t=t, robots=tuple(commanded), reference=q0,
            phase=self.phase_of(t), separation=measures.separation, min_separation=measures.min_separation,
            separation_error=measures.separation_error, min_separation_so_far=self.min_separation,
            deadline_misses=deadline_misses, stop_reason=reason, path_heading=path_heading,
            true_separation=true.separation if true else math.nan,
            true_separation_error=true.separation_error if true else math.nan,
        )

    @staticmethod
    def final(last: TickSnapshot | None, reason: str) -> TickSnapshot | None:
        """The run's last tick as it ended: every robot stopped and let go, the stop's reason."""
        if last is None:
            return None
        robots = tuple(replace(r, v_cmd=0.0, omega_cmd=0.0, link=LinkState.CLOSED) for r in last.robots)
        return replace(last, robots=robots, stop_reason=reason)


def _pairs(adjacency: Any) -> list[tuple[int, int]] | None:
    if adjacency is None:
        return None
    a = np.asarray(adjacency).tolist()  # rows of floats: indexed here a pair at a time
    pairs = [(i, j) for i in range(len(a)) for j in range(i + 1, len(a)) if a[i][j]]
    return pairs or None
