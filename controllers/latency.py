"""Actuation dead time: a robot acts on a velocity command some time after it is sent.

On AMRISim the first SIP that shows a new command comes ~0.2 s after it; a real P3-DX answers somewhere
between that and at once. A controller that closes its loop on the measured velocity puts that whole dead
time inside the loop and weaves. The deployment instead keeps, per robot, the log of the commands it
sent, takes the robot's velocity to be the command it acts on, and predicts its pose over the dead time
from the commands still on their way (a Smith predictor on the unicycle). The dead time itself is
identified online from the same log and the measured velocities (`DeadTimeEstimator`).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections import deque
from dataclasses import dataclass

import numpy as np

from controllers.graph import Array

LOG_SECONDS = 10.0  # how much command history is kept: the estimator's window plus the longest dead time
DEAD_TIMES = np.round(np.arange(0.0, 0.501, 0.02), 3)  # s, the candidates the estimator chooses among
STEP = 0.02  # s, the grid on which the estimator models the servo (as fine as the candidates)


class CommandLog:
    """The (v, omega) commands sent to one robot, with the clock time each was sent (ascending)."""

    def __init__(self, seconds: float = LOG_SECONDS) -> None:
        self.seconds = seconds
        self._t: deque[float] = deque()
        self._vw: deque[tuple[float, float]] = deque()

    def add(self, t: float, v: float, omega: float) -> None:
        if self._t and t < self._t[-1]:
            raise ValueError(f"commands must be logged in time order ({t} after {self._t[-1]})")
        self._t.append(t)
        self._vw.append((v, omega))
        while len(self._t) > 2 and self._t[1] < t - self.seconds:  # keep the one in force at the window's start
            self._t.popleft()
            self._vw.popleft()

    def __len__(self) -> int:
        return len(self._t)

    def arrays(self) -> tuple[Array, Array]:
        """Send times (K,) and commands (K, 2)."""
        return np.fromiter(self._t, float, len(self._t)), np.array(self._vw, float).reshape(-1, 2)

    def in_force(self, t: float, before: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
        """The last command sent at or before `t` (`before` if none was)."""
        i = bisect_right(self._t, t)
        return self._vw[i - 1] if i else before

    def segments(self, t0: float, t1: float, before: tuple[float, float] = (0.0, 0.0)) -> list[tuple[float, float, float]]:
        """`(duration, v, omega)` of the commands in force over `[t0, t1)`, in order."""
        if t1 <= t0:
            return []
        times = self._t  # the last few are asked for: a deque indexes from its nearer end
        i = bisect_right(times, t0)
        out, start, current = [], t0, self._vw[i - 1] if i else before
        while i < len(times) and times[i] < t1:
            out.append((times[i] - start, *current))
            start, current = times[i], self._vw[i]
            i += 1
        out.append((t1 - start, *current))
        return [s for s in out if s[0] > 0]


def unicycle_arc(x: float, y: float, theta: float, v: float, omega: float, h: float) -> tuple[float, float, float]:
    """Exact motion over `h` s at constant (v, omega)."""
    turn = omega * h
    mid = theta + turn / 2.0
    chord = v * h if abs(turn) < 1e-9 else v * h * math.sin(turn / 2.0) / (turn / 2.0)
    return x + chord * math.cos(mid), y + chord * math.sin(mid), theta + turn


def predict_pose(
    pose: tuple[float, float, float], t_pose: float, t_to: float, log: CommandLog, dead_time: float,
    before: tuple[float, float] = (0.0, 0.0),
) -> tuple[float, float, float]:
    """The pose at `t_to` of a robot that was at `pose` at `t_pose` and acts on each command `dead_time` s
    after it was sent (`before`: its velocity ahead of the first logged command)."""
    x, y, theta = pose
    for h, v, w in log.segments(t_pose - dead_time, t_to - dead_time, before):
        x, y, theta = unicycle_arc(x, y, theta, v, w, h)
    return x, y, theta


@dataclass(frozen=True)
class Accelerations:
    """How fast the robot's own servo ramps toward a command (CONFIG TransAccel/Decel, RotAccel/Decel, SI)."""

    trans_accel: float = 0.3
    trans_decel: float = 0.3
    rot_accel: float = math.radians(100)
    rot_decel: float = math.radians(100)

    def ramp(self, velocity: Array, target: Array, h: float) -> Array:
        """`(..., 2)` velocities `(v, omega)` one step of `h` s toward their targets, as the servo ramps."""
        return ramp(velocity, target, np.array([self.trans_accel, self.rot_accel]),
                    np.array([self.trans_decel, self.rot_decel]), h)


def ramp(current: Array, target: Array, accel: float | Array, decel: float | Array, h: float) -> Array:
    """Velocities one step of `h` s toward their targets: `accel` while speeding up, `decel` while slowing
    or reversing, as the firmware's servo does (elementwise)."""
    speeding_up = ((current * target > 0) & (np.abs(target) > np.abs(current))) | (current == 0.0)
    step = np.where(speeding_up, accel, decel) * h
    return current + np.clip(target - current, -step, step)


def _servo(targets: Array, start: Array, accel: Array, decel: Array) -> Array:
    """(C, G, 2): from `start` (2,), each row's (v, omega) stepped by `ramp` toward its `targets` (C, G-1, 2)
    on the grid, with the steps' limits `accel` and `decel` (2,) already times the grid's step.

    `ramp` one grid step at a time (its cost is numpy's per call, a grid of 250 steps each estimate), in
    buffers of its own; where the servo speeds up as fast as it slows down (a P3-DX's CONFIG says so), the
    step is the same whichever way it goes, and which way is not asked: the same numbers in a third of the
    calls."""
    rows, steps = targets.shape[0], targets.shape[1]
    model = np.empty((steps + 1, rows, 2))  # grid-major: each step's rows one block
    current = model[0] = np.tile(start, (rows, 1))
    by_step = np.ascontiguousarray(targets.transpose(1, 0, 2))
    symmetric = bool(np.array_equal(accel, decel))
    low, step, change = -accel, accel, np.empty((rows, 2))
    for target, out in zip(by_step, model[1:], strict=True):  # each step's targets, and where its state goes
        if not symmetric:
            speeding_up = ((current * target > 0) & (np.abs(target) > np.abs(current))) | (current == 0.0)
            step = np.where(speeding_up, accel, decel)
            low = -step
        np.subtract(target, current, out=change)
        change.clip(low, step, out=change)  # np.maximum then np.minimum, in one call
        current = np.add(current, change, out=out)
    return model.transpose(1, 0, 2)


class DeadTimeEstimator:
    """Identifies one robot's actuation dead time from its command log and its measured velocities.

    For every candidate dead time the robot's velocity is modelled as its servo ramping (CONFIG
    accelerations) toward the command sent that long before; the candidate whose model explains the
    measured (v, l omega) of the last `window` seconds best wins (a few ms of numpy per update). Only a
    window in which the commands changed tells anything; otherwise the last estimate stands. A new winner
    must beat the current one clearly (hysteresis), so noise does not make the estimate hop.
    """

    def __init__(
        self, prior: float = 0.15, accelerations: Accelerations = Accelerations(), window: float = 5.0,
        lever: float = 0.3, candidates: Array = DEAD_TIMES, min_change: float = 0.05,
    ) -> None:
        self.estimate, self.acc, self.window, self.lever = float(prior), accelerations, window, lever
        self.candidates = np.asarray(candidates, float)
        self.min_change = min_change  # m/s of command change (v + l omega) a window needs to be informative
        self._samples: deque[tuple[float, float, float]] = deque()
        self.identified = False  # True once a window was informative
        self.settled = 0  # informative updates in a row that kept the estimate

    def add_measurement(self, t: float, v: float, omega: float) -> None:
        self._samples.append((t, v, omega))
        while self._samples and self._samples[0][0] < t - self.window:
            self._samples.popleft()

    def update(self, log: CommandLog) -> float:
        """Re-identify from the current window; returns the estimate (s)."""
        if len(self._samples) < 10 or len(log) < 2:
            return self.estimate
        s = np.array(self._samples)
        t, measured = s[:, 0], s[:, 1:]
        # The servo on a fine grid: step g integrates [grid[g], grid[g+1]) toward the command in force at
        # the START of the step (a command sent the instant a SIP left is not in that SIP); sample k is
        # the state at the grid point nearest its time.
        grid = t[0] + STEP * np.arange(int(round((t[-1] - t[0]) / STEP)) + 1)
        sent, values = log.arrays()
        index = np.searchsorted(sent, grid[None, :-1] - self.candidates[:, None], side="right") - 1
        targets = np.where((index >= 0)[..., None], values[np.maximum(index, 0)], 0.0)  # (C, G-1, 2)
        change = np.abs(np.diff(targets[0], axis=0)).sum(axis=0) @ (1.0, self.lever)
        if change < self.min_change:
            return self.estimate
        model = _servo(targets, measured[0], np.array([self.acc.trans_accel, self.acc.rot_accel]) * STEP,
                       np.array([self.acc.trans_decel, self.acc.rot_decel]) * STEP)
        miss = model[:, np.round((t - t[0]) / STEP).astype(int)] - measured[None]
        cost = np.sum(miss[..., 0] ** 2 + (self.lever * miss[..., 1]) ** 2, axis=1)
        # SIPs and commands both come once a tick, so dead times within one tick of each other often fit
        # alike: take the middle of the candidates that fit as well as the best
        fits = np.flatnonzero(cost <= cost.min() * 1.05 + 1e-12)
        best = int(fits[len(fits) // 2])
        current_i = int(np.argmin(np.abs(self.candidates - self.estimate)))
        if not self.identified or cost[best] < 0.8 * cost[current_i]:
            self.settled = 0 if self.candidates[best] != self.estimate else self.settled + 1
            self.estimate = float(self.candidates[best])
        else:
            self.settled += 1
        self.identified = True
        return self.estimate
