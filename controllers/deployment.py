"""Eq. 22 on unicycles: the learned shared policy drives the point `l` ahead of each robot's axle.

A P3-DX is a unicycle `(x, y, theta)` commanded in `(v, omega)`. The point `l` ahead of its axle centre,
`q = (x, y) + l (cos theta, sin theta)`, has velocity `p = R(theta) [v; l omega]`, which eq. 22 inverts
exactly for `l > 0`; so the formation errors `e_i` are formed from these points, never from the axles.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from controllers.formation import Formation, local_errors
from controllers.graph import Array, effective_pinning, range_adjacency
from controllers.latency import Accelerations, CommandLog, predict_pose, unicycle_arc
from controllers.reference import LineThenCircle, Reference

# The P3-DX limits `simulate_deployment` models by default. The real clamp is `drivers.robot.V_LIMIT`,
# `W_LIMIT`: this package is pure math and may not import the driver, so the model keeps its own copy.
V_MAX = 0.4  # m/s
OMEGA_MAX = 0.4  # rad/s
SETTLE_STEP = 200  # the formation has formed by this step: spacing statistics are judged from it on
LAST_STEPS = 150  # the settled end of a run: its statistics are over the last 150 steps
# Look-ahead of the controlled point. Measured on the 2-robot run with the learned gain (noisy odometry):
# circle spacing RMS 0.9 / 0.45 / 0.7 cm for l = 0.25 / 0.3 / 0.35 m (2.0 cm at the usual 0.15 m).
DEFAULT_LOOKAHEAD = 0.3


@dataclass(frozen=True)
class Policy:
    """The shared policy `u = -k_q e_q - k_p e_p (+ a0)`.

    `feedforward` adds the reference acceleration `a0(t)` to every robot's action. It leaves the error
    dynamics and so the LQR cost ratio unchanged, and removes the forcing of the error system by `a0`.
    Off by default: on the 2-robot run the spacing error left after step 200 is the learned gain's slowly
    decaying start transient, not `a0`, and measured with the default look-ahead it is smaller without.
    """

    k_q: float
    k_p: float
    feedforward: bool = False

    def actions(self, errors: Array, a0: Array) -> Array:
        u = -self.k_q * errors[:, :2] - self.k_p * errors[:, 2:]
        return u + a0 if self.feedforward else u

    @property
    def fingerprint(self) -> str:
        """What every agent of a formation must run alike."""
        return f"k_q={self.k_q:.9g} k_p={self.k_p:.9g} ff={int(self.feedforward)}"


@dataclass(frozen=True)
class CentralisedPolicy:
    """`u = -K e` with one gain over every robot's error (the centralised LQR optimum): the benchmark the
    learned shared policy is deployed beside. `K` is (2N, 4N), for the errors stacked robot by robot."""

    gain: Array
    feedforward: bool = False

    def actions(self, errors: Array, a0: Array) -> Array:
        u = -(self.gain @ errors.reshape(-1)).reshape(-1, 2)
        return u + a0 if self.feedforward else u

    @property
    def fingerprint(self) -> str:
        digest = hashlib.sha256(np.ascontiguousarray(self.gain, dtype=float).tobytes()).hexdigest()[:12]
        return f"centralised K={digest} ff={int(self.feedforward)}"


@dataclass(frozen=True)
class ControlStep:
    """One tick's output: UNCLAMPED `(v, omega)` per robot (non-finite stays non-finite) and what led to it.

    Only `v` and `omega` are required: a scripted controller (a test's, a user's) forms no errors and
    follows no reference, and the records then say so (|e_i| 0, the reference NaN, every pair neighbours).
    """

    v: Array  # (N,)
    omega: Array  # (N,)
    errors: Array | None = None  # (N, 4) local errors (e_qx, e_qy, e_px, e_py) of the controlled points
    adjacency: Array | None = None  # (N, N) who hears whom; None: all pairs (the separation is over them)
    reference: tuple[Array, Array] | None = None  # (q0, p0) at t; None: no reference
    actions: Array | None = None  # (N, 2) the policy's u_i; None: no policy
    points: Array | None = None  # (N, 2) the controlled points' velocities p_i and ...
    headings: Array | None = None  # (N,) ... the headings eq. 22 turns `p_i + u_i dt` into (v, omega) with
    pinning: Array | None = None  # (N,) b_i, isolated robots included: who sees the reference
    accelerations: Array | None = None  # (N, 2) the reference's acceleration a0 at each row's run time

    def with_commands(self, v: Array, omega: Array, actions: Array) -> ControlStep:
        """This step with other commands and the actions they came from: `dataclasses.replace(self, v=..., omega=...,
        actions=...)`, copied by its fields' dict (no field is derived from another), a fraction of replace's cost
        (an env's step, every tick)."""
        step = object.__new__(ControlStep)
        step.__dict__.update(self.__dict__, v=v, omega=omega, actions=actions)
        return step


def controlled_points(poses: Array, velocities: Array, lookahead: float) -> tuple[Array, Array]:
    """Positions and velocities (N, 2) of the points `lookahead` ahead of the axles."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    v, w = velocities[:, 0], velocities[:, 1] * lookahead
    # columns side by side as `np.array(...).T` (a view): np.stack's same numbers at a quarter of its cost
    q = poses[:, :2] + lookahead * np.array((c, s)).T
    p = np.array((v * c - w * s, v * s + w * c)).T
    return q, p


def point_reference(q0: Array, p0: Array, a0: Array, lookahead: float) -> tuple[Array, Array]:
    """`(q0, p0)` of the path the controlled points must follow for the AXLES to follow the reference `(q0, p0, a0)`.

    A point `l` ahead of an axle that tracks a path with its heading along the tangent runs `l` ahead of
    it along that tangent. Tracking the reference itself with the point leaves the axle inside every curve
    and the heading off the path by asin(l / R) (17 deg at l = 0.3 on the 1 m circle). The shift is the same
    for every robot, so the errors between neighbours are unchanged, and so is `a0` to first order.
    """
    if np.shape(p0) == (2,):  # one time, the run loop's
        return _point_reference_at_one(q0, p0, a0, lookahead)
    speed = np.linalg.norm(p0, axis=-1, keepdims=True)
    moving = speed > 1e-6  # a reference at rest has no tangent: no shift
    tangent = np.where(moving, p0 / np.where(moving, speed, 1.0), 0.0)
    turning = a0 - np.sum(a0 * tangent, axis=-1, keepdims=True) * tangent  # d(tangent)/dt = a_perp / |p0|
    return q0 + lookahead * tangent, p0 + lookahead * np.where(moving, turning / np.where(moving, speed, 1.0), 0.0)


def _point_reference_at_one(q0: Array, p0: Array, a0: Array, lookahead: float) -> tuple[Array, Array]:
    """`point_reference` for one time, (2,) vectors: the same sums and products on floats (the norm as numpy
    forms it, the root of the sum of the squares), a fifth of the numpy calls."""
    (qx, qy), (px, py), (ax, ay) = q0.tolist(), p0.tolist(), a0.tolist()
    speed = math.sqrt(px * px + py * py)
    if not speed > 1e-6:  # a reference at rest has no tangent: no shift
        return np.array((qx + lookahead * 0.0, qy + lookahead * 0.0)), np.array((px + lookahead * 0.0, py + lookahead * 0.0))
    tx, ty = px / speed, py / speed
    along = ax * tx + ay * ty
    turning = (ax - along * tx, ay - along * ty)
    return (np.array((qx + lookahead * tx, qy + lookahead * ty)),
            np.array((px + lookahead * (turning[0] / speed), py + lookahead * (turning[1] / speed))))


def unicycle_commands(p_cmd: Array, theta: Array, lookahead: float) -> tuple[Array, Array]:
    """Eq. 22: `v = p_x cos + p_y sin`, `omega = (-p_x sin + p_y cos) / l`."""
    c, s = np.cos(theta), np.sin(theta)
    return p_cmd[:, 0] * c + p_cmd[:, 1] * s, (-p_cmd[:, 0] * s + p_cmd[:, 1] * c) / lookahead


class FormationController:
    """The deployed controller of every robot: range graph, local errors, shared policy, eq. 22.

    Stateless between ticks: each `step` uses only its arguments (poses and velocities of the robots in
    the world frame, as `plan` and `step_planned` carry them to when a command acts) and the run time they are for.
    The controlled points follow `point_reference`, so the axles and headings follow the reference.
    """

    def __init__(
        self, formation: Formation, reference: Reference, policy: Policy | CentralisedPolicy,
        lookahead: float = DEFAULT_LOOKAHEAD, dt: float = 0.1,
    ) -> None:
        if not lookahead > 0:
            raise ValueError(f"look-ahead must be > 0 m, got {lookahead!r}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        self.formation, self.reference, self.policy = formation, reference, policy
        self.lookahead, self.dt = float(lookahead), float(dt)

    def step(self, t: float, poses: Array, velocities: Array) -> ControlStep:
        poses, velocities = np.asarray(poses, dtype=float), np.asarray(velocities, dtype=float)
        q, p = controlled_points(poses, velocities, self.lookahead)
        q0, p0, a0 = self.reference.at(t)
        adjacency = range_adjacency(q, self.formation.comm_range)
        pinning = effective_pinning(adjacency, self.formation.pinning_array)
        errors = local_errors(q, p, self.formation.offset_array, adjacency, pinning, *point_reference(q0, p0, a0, self.lookahead))
        v, omega, actions = self._eq22(p, poses[:, 2], self.policy.actions(errors, a0))
        return ControlStep(v=v, omega=omega, errors=errors, adjacency=adjacency, reference=(q0, p0), actions=actions,
                           points=p, headings=poses[:, 2], pinning=pinning, accelerations=np.array((a0,) * len(p)))

    def command(self, step: ControlStep, actions: Array) -> ControlStep:
        """`step` with the commands of eq. 22 for `actions` (N, 2), the u_i of each robot's controlled point:
        the policy's, or an external learner's or an exploring one's in its place (the errors are the same)."""
        assert step.points is not None and step.headings is not None, "a step of this controller"
        v, omega, actions = self._eq22(step.points, step.headings, actions)
        return step.with_commands(v, omega, actions)

    def _eq22(self, points: Array, headings: Array, actions: Array) -> tuple[Array, Array, Array]:
        """`(v, omega)` that take each controlled point to `p_i + u_i dt`, and the actions `u_i` as (N, 2) floats.
        `step` forms its step with the policy's at once (not one step, then another with its commands)."""
        actions = np.asarray(actions, dtype=float).reshape(-1, 2)
        v, omega = unicycle_commands(points + actions * self.dt, headings, self.lookahead)
        return v, omega, actions


@dataclass(frozen=True)
class Plan:
    """A robot as the controller sees it: its pose at clock time `at`, when the command now being formed
    takes effect, and the velocity it then has (the command it acts on; the measured one lags)."""

    at: float
    pose: tuple[float, float, float]
    velocity: tuple[float, float]

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """Carried from `at` to `t` at its velocity (neighbours' plans are a few hundred ms apart at most)."""
        return unicycle_arc(*self.pose, *self.velocity, t - self.at)


def plan(
    pose: tuple[float, float, float], t_pose: float, measured: tuple[float, float], now: float, log: CommandLog,
    dead_time: float,
) -> Plan:
    """The plan of a robot last seen at `pose` at `t_pose` (moving at `measured` before its first logged command)."""
    return Plan(now + dead_time, predict_pose(pose, t_pose, now + dead_time, log, dead_time, measured),
                log.in_force(now, measured))


class Control(Protocol):
    """A controller as the run loop sees it (`FormationController`, or a test's scripted one)."""

    def step(self, t: float, poses: Array, velocities: Array) -> ControlStep: ...


def step_planned(controller: Control, t: float, now: float, plans: Sequence[Plan], ahead: Sequence[float | None]) -> ControlStep:
    """Each robot's command from the team as it will be when that command takes effect.

    `ahead[i]` is robot i's dead time (None: not ours to command, a peer's). Robots with the same dead
    time share one controller step at run time `t + ahead`; the other plans are carried to that time.
    """
    n = len(plans)
    steps: dict[float, ControlStep] = {}
    v, omega = np.zeros(n), np.zeros(n)
    errors, actions, points, headings = np.zeros((n, 4)), np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n)
    pinning, accelerations = np.zeros(n), np.zeros((n, 2))
    first: ControlStep | None = None
    velocities = np.array([p.velocity for p in plans])  # the same at every dead time
    for i, d in enumerate(ahead):
        if d is None:
            continue
        if d not in steps:
            poses = np.array([p.pose_at(now + d) for p in plans])
            steps[d] = controller.step(t + d, poses, velocities)
        out = steps[d]
        first = out if first is None else first
        v[i], omega[i] = np.asarray(out.v, float)[i], np.asarray(out.omega, float)[i]
        if out.errors is not None:
            errors[i] = np.asarray(out.errors)[i]
        if out.actions is not None:
            actions[i] = np.asarray(out.actions)[i]
        if out.points is not None and out.headings is not None:
            points[i], headings[i] = out.points[i], out.headings[i]
        if out.pinning is not None and out.accelerations is not None:
            pinning[i], accelerations[i] = out.pinning[i], out.accelerations[i]
    formed = first is not None and first.points is not None  # by a FormationController: its rows are all there
    return ControlStep(v=v, omega=omega, errors=errors, adjacency=None if first is None else first.adjacency,
                       reference=None if first is None else first.reference, actions=actions,
                       points=points if formed else None, headings=headings if formed else None,
                       pinning=pinning if formed else None, accelerations=accelerations if formed else None)


@dataclass(frozen=True)
class SpacingStats:
    rms: float
    max: float


@dataclass(frozen=True)
class DeploymentResult:
    times: Array  # (T+1,)
    poses: Array  # (T+1, N, 3) true axle poses
    commands: Array  # (T, N, 2) applied (saturated) (v, omega)
    errors: Array  # (T, N, 4)
    reference: Array  # (T+1, 2) q0
    separation_error: Array  # (T+1,) |q_1 - q_2| - |offset_1 - offset_2| of the first two robots' axles
    phases: dict[str, SpacingStats] = field(default_factory=dict)  # "straight", "circle", "after_settle", ...


def simulate_deployment(
    controller: FormationController,
    start_poses: Array,
    steps: int = 500,
    v_max: float = V_MAX,
    omega_max: float = OMEGA_MAX,
    velocity_noise: tuple[float, float] = (0.0, 0.0),
    pose_noise: tuple[float, float] = (0.0, 0.0),
    seed: int = 0,
    *,
    dead_time: float = 0.0,
    accelerations: Accelerations | None = None,
    planned: float | None = None,
    substeps: int = 10,
) -> DeploymentResult:
    """Run `controller` on N unicycles at its `dt` from rest at `start_poses` (N, 3).

    The plant is a MODEL of the robots, not the project's safety clamp: `|v| <= v_max`,
    `|omega| <= omega_max`; each command acts `dead_time` s after it is given, through a servo ramping at
    `accelerations` (None: at once). The controller sees the true state plus optional Gaussian noise (std
    of (v, omega) and of (position, heading)), a stand-in for filtered encoder odometry. With `planned`
    it is deployed as the runner deploys it (`plan`, `step_planned`) with that dead time; with None it
    closes its loop on the measured velocity.
    """
    rng = np.random.default_rng(seed)
    poses = np.asarray(start_poses, dtype=float).copy()
    n, dt = poses.shape[0], controller.dt
    h = dt / substeps
    velocities = np.zeros((n, 2))  # what the wheels do
    limits = np.array([v_max, omega_max])
    logs = [CommandLog() for _ in range(n)]
    given: list[tuple[float, Array]] = []  # (time, commands) not yet acted on
    target = np.zeros((n, 2))
    history_poses, commands, errors = [poses], [], []
    for k in range(steps):
        t = k * dt
        seen_poses = poses + rng.normal(0.0, 1.0, (n, 3)) * [pose_noise[0], pose_noise[0], pose_noise[1]]
        seen_vel = velocities + rng.normal(0.0, 1.0, (n, 2)) * velocity_noise
        if planned is None:
            out = controller.step(t, seen_poses, seen_vel)
        else:
            plans = [plan(tuple(seen_poses[i]), t, tuple(seen_vel[i]), t, logs[i], planned) for i in range(n)]
            out = step_planned(controller, t, t, plans, [planned] * n)
        command = np.clip(np.nan_to_num(np.stack([out.v, out.omega], axis=1), nan=0.0), -limits, limits)
        for i in range(n):
            logs[i].add(t, *command[i])
        given.append((t + dead_time, command))
        for j in range(substeps):
            while given and given[0][0] <= t + j * h + 1e-9:
                target = given.pop(0)[1]
            velocities = target if accelerations is None else accelerations.ramp(velocities, target, h)
            poses = np.array([unicycle_arc(x, y, th, v, w, h) for (x, y, th), (v, w) in zip(poses, velocities, strict=True)])
        history_poses.append(poses)
        commands.append(command)
        errors.append(out.errors)
    times = dt * np.arange(steps + 1)
    all_poses = np.array(history_poses)
    offsets = controller.formation.offset_array
    gap = np.linalg.norm(all_poses[:, 0, :2] - all_poses[:, 1, :2], axis=1) if n > 1 else np.zeros(steps + 1)
    desired = float(np.linalg.norm(offsets[0] - offsets[1])) if n > 1 else 0.0
    separation = gap - desired
    return DeploymentResult(
        times=times,
        poses=all_poses,
        commands=np.array(commands),
        errors=np.array(errors),
        reference=controller.reference.at(times)[0],
        separation_error=separation,
        phases=_phase_stats(separation, controller.reference, dt, steps),
    )


def _phase_stats(separation: Array, reference: Reference, dt: float, steps: int) -> dict[str, SpacingStats]:
    """Spacing statistics after the settling step, and on the straight part and the circle of a LineThenCircle."""
    windows = {"after_settle": (SETTLE_STEP, steps + 1), "last_150": (max(steps + 1 - LAST_STEPS, 0), steps + 1)}
    if isinstance(reference, LineThenCircle):
        turn = int(round(reference.turn_time / dt))
        windows["straight"] = (SETTLE_STEP, turn)
        windows["circle"] = (turn, steps + 1)
    stats = {}
    for name, (lo, hi) in windows.items():
        part = separation[lo:hi]
        if part.size:
            stats[name] = SpacingStats(rms=float(np.sqrt(np.mean(part**2))), max=float(np.max(np.abs(part))))
    return stats
