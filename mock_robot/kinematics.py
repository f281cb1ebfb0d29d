"""The drive under the firmware: setpoints -> ramped (v, omega) -> wheels -> true pose and odometry.

A unicycle integrated in substeps finer than the SIP cycle. The wheels' measured travel (encoder
noise) drives the odometry, their ground travel (slip) drives the true pose, so the two diverge the
way a real robot's do. Deterministic for a given numpy Generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from drivers.geometry import wrap_angle
from drivers.params import RobotParams


@dataclass(frozen=True)
class MotionLimits:
    """Current speed and acceleration limits, in the firmware's units (mm/s, mm/s^2, deg/s, deg/s^2)."""

    trans_vel_max: float
    rot_vel_max: float
    trans_accel: float
    trans_decel: float
    rot_accel: float
    rot_decel: float

    def with_(self, **changes: float) -> MotionLimits:
        return replace(self, **changes)


@dataclass
class Setpoint:
    """What the host asked for: a translational speed or a distance to go, and either a rotational
    speed or a heading."""

    v: float = 0.0  # mm/s, used when distance is None
    w: float = 0.0  # rad/s, used when heading is None
    heading: float | None = None  # rad in the odometric frame (HEAD / DHEAD / DCHEAD)
    wheels: bool = False  # set by VEL2 (independent wheels); VEL/RVEL switch back
    distance: float | None = None  # mm still to travel along the heading (MOVE), servoed to stop on it

    @property
    def idle(self) -> bool:
        return self.v == 0.0 and self.w == 0.0 and self.heading is None and self.distance is None


@dataclass
class Pose:
    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0

    def step(self, ds: float, dth: float) -> None:
        """Advance along an arc of length ds turning by dth: exact for any arc, so steps may be long."""
        half = dth / 2.0
        mid = self.theta + half
        chord = ds if abs(dth) < 1e-9 else ds * math.sin(half) / half
        self.x += chord * math.cos(mid)
        self.y += chord * math.sin(mid)
        self.theta = wrap_angle(self.theta + dth)


MOVE_DONE_MM = 1.0  # a MOVE within this of its goal stops there
NORMALS_AHEAD = 512  # standard normals a drive draws at a time for its noise


def _toward(current: float, target: float, step: float) -> float:
    """`current` moved at most `step` toward `target`."""
    if abs(target - current) <= step:
        return target
    return current + math.copysign(step, target - current)


def _ramp(current: float, target: float, accel: float, decel: float, dt: float) -> float:
    """Move `current` toward `target`: `accel` while speeding up, `decel` while slowing or reversing."""
    speeding_up = (current * target > 0 and abs(target) > abs(current)) or current == 0.0
    return _toward(current, target, (accel if speeding_up else decel) * dt)


STAGE_SNAP = (10.0, 0.05)  # mm/s, rad/s: Stage's accel_thresh and rot_accel_thresh


def _stage_ramp(current: float, target: float, accel: float, decel: float, dt: float, snap: float) -> float:
    """Stage's velocity law (MobileSim, AMRISim: model_position.c `accelerate`), per step `dt`.

    A change within `snap` of the current speed's magnitude applies at once, and so does any change from
    forward to backward (Stage's slow-down-backwards branch takes it and caps it at the target); a
    change from backward to forward ramps at the deceleration all the way. The recorded rotations show
    all three: +15 -> -8 deg/s in one cycle, -16 -> +14 too (|14| is within 2.9 of |16|), -8 -> +16 at
    10 deg/s per cycle.
    """
    if abs(abs(current) - abs(target)) <= snap or current > 0.0 > target:
        return target
    speeding_up = (current >= 0.0 and target > current) or (current <= 0.0 and target < current)
    return _toward(current, target, (accel if speeding_up else decel) * dt)


class Drive:
    """Differential drive of one robot: actual (v, w), the true pose, the odometry, encoder travel.

    `encoder_noise` and `slip` are relative std devs, drawn per wheel and substep: of the measured
    travel (what the encoders count) and of the ground travel (what moves the true pose)."""

    def __init__(self, params: RobotParams, rng: np.random.Generator, *, substep_s: float = 0.01,
                 encoder_noise: float = 0.0, slip: float = 0.0, stage_ramp: bool = False) -> None:
        self.params = params
        self.stage_ramp = stage_ramp
        self.rng = rng
        self.substep_s = substep_s
        self.encoder_noise = encoder_noise
        self.slip = slip
        self.v = 0.0  # mm/s, actual
        self.w = 0.0  # rad/s, actual
        self.true_pose = Pose()  # metres, radians, in the start frame
        self.odometry = Pose()  # millimetres, radians, as the firmware integrates it
        self.wheel_travel = [0.0, 0.0]  # left, right measured travel in mm (encoder packets)
        # standard normals drawn ahead from `rng`, and the next
        self._normals: list[float] = []
        self._next = 0

    def _normal(self, scale: float) -> float:
        """One draw of `rng.normal(0, scale)`: the same stream, the same values (numpy's `normal` is
        `loc + scale * standard_normal`, one after the other), drawn a block at a time (a numpy call a
        substep was a third of an emulated tick), as floats (a numpy scalar a draw was a tenth of it)."""
        if self._next == len(self._normals):
            self._normals, self._next = self.rng.standard_normal(NORMALS_AHEAD).tolist(), 0
        value = self._normals[self._next]
        self._next += 1
        return 0.0 + scale * value

    def _normal_pair(self, scale: float) -> tuple[float, float]:
        """Two draws of `_normal(scale)`, one a wheel, in one call while the block holds both (a substep takes
        two or four)."""
        i = self._next
        if i + 2 > len(self._normals):
            return self._normal(scale), self._normal(scale)
        self._next = i + 2
        return 0.0 + scale * self._normals[i], 0.0 + scale * self._normals[i + 1]

    @property
    def moving(self) -> bool:
        return self.v != 0.0 or self.w != 0.0

    def reset_odometry(self) -> None:
        """SETO / a fresh boot: odometry back to (0, 0, 0); the true pose is where the robot is."""
        self.odometry = Pose()
        self.wheel_travel = [0.0, 0.0]

    def halt(self) -> None:
        """Power gone: the wheels stop where they are."""
        self.v = self.w = 0.0

    def target(self, sp: Setpoint, lim: MotionLimits) -> tuple[float, float]:
        """(v, w) the servo aims at now: speeds clamped to the limits; a distance or a heading servoed
        to stop on it (the fastest speed from which the deceleration still stops in what is left)."""
        if sp.distance is None:
            v = max(-lim.trans_vel_max, min(lim.trans_vel_max, sp.v))
        elif abs(sp.distance) > MOVE_DONE_MM:
            v = math.copysign(min(lim.trans_vel_max, math.sqrt(2.0 * lim.trans_decel * abs(sp.distance))), sp.distance)
        else:
            v = 0.0
        w_max = math.radians(lim.rot_vel_max)
        if sp.heading is None:
            return v, max(-w_max, min(w_max, sp.w))
        err = wrap_angle(sp.heading - self.odometry.theta)
        w = math.copysign(min(w_max, math.sqrt(2.0 * math.radians(lim.rot_decel) * abs(err))), err)
        return v, w if abs(err) > 1e-4 else 0.0

    def advance(self, dt: float, sp: Setpoint, lim: MotionLimits) -> None:
        """Integrate `dt` seconds toward the setpoint under the limits (an idle robot costs nothing).

        Substep by substep (a tick's ~10 a robot, the emulator's most of it): what a substep does not change is
        formed once, the limits in rad and, unless a heading or a distance is servoed, the target."""
        idle = sp.idle  # changes only when a MOVE arrives (below)
        if idle and not self.moving:
            return
        ta, td = lim.trans_accel, lim.trans_decel
        ra, rd = math.radians(lim.rot_accel), math.radians(lim.rot_decel)
        v_snap, w_snap = STAGE_SNAP
        noisy = bool(self.encoder_noise or self.slip)
        servoed = sp.heading is not None or sp.distance is not None
        vt, wt = self.target(sp, lim)
        while dt > 1e-12:
            if idle and not self.moving:
                return
            if servoed:
                vt, wt = self.target(sp, lim)
            cruising = not noisy and (vt, wt) == (self.v, self.w) and sp.heading is None and sp.distance is None
            h = dt if cruising else min(self.substep_s, dt)
            dt -= h
            if self.stage_ramp:
                self.v = _stage_ramp(self.v, vt, ta, td, h, v_snap)
                self.w = _stage_ramp(self.w, wt, ra, rd, h, w_snap)
            else:
                self.v = _ramp(self.v, vt, ta, td, h)
                self.w = _ramp(self.w, wt, ra, rd, h)
            travelled = self._move(h)
            if sp.distance is not None:
                sp.distance -= travelled
                if abs(sp.distance) <= MOVE_DONE_MM and self.v == 0.0:
                    sp.distance, sp.v = None, 0.0  # arrived: the MOVE is over
                    idle = sp.idle

    def _move(self, h: float) -> float:
        """Integrate `h` seconds at the current (v, w); returns the odometric travel in mm."""
        left, right = self.params.wheels_from_unicycle(self.v, self.w)
        dl, dr = left * h, right * h
        ml, mr, gl, gr = dl, dr, dl, dr
        if self.encoder_noise:
            nl, nr = self._normal_pair(self.encoder_noise)
            ml, mr = dl * (1.0 + nl), dr * (1.0 + nr)
        if self.slip:
            sl, sr = self._normal_pair(self.slip)
            gl, gr = dl * (1.0 + sl), dr * (1.0 + sr)
        half = self.params.diff_conv / 2.0  # rad per mm of wheel difference
        travelled = (ml + mr) / 2.0
        self.odometry.step(travelled, (mr - ml) * half)
        self.true_pose.step((gl + gr) / 2000.0, (gr - gl) * half)
        self.wheel_travel[0] += ml
        self.wheel_travel[1] += mr
        return travelled
