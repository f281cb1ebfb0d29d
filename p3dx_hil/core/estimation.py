"""The application's state estimate: a unicycle EKF (filterpy) over the driver's world-frame odometry.

The driver (`drivers.odometry`) turns SIP counters into `Odometry`; what a run believes about a robot
between and across SIPs is this filter's, configured by the run config's `filter` block
(`filter_noise`). It lives here, not in the driver, so that the driver and the CLI's `--help` never
import filterpy or scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from drivers.geometry import wrap_angle
from drivers.odometry import Odometry
from p3dx_hil.config.run import FilterConfig

_DEFAULT = FilterConfig()  # the measurement noise a run uses unless its config says otherwise


@dataclass(frozen=True)
class FilterNoise:
    """Standard deviations of the filter's models (SI units)."""

    position: float = _DEFAULT.position_std  # m, odometry pose measurement
    heading: float = _DEFAULT.heading_std  # rad
    velocity: float = _DEFAULT.velocity_std  # m/s, wheel-speed measurement
    turn_rate: float = _DEFAULT.turn_rate_std  # rad/s
    accel: float = 0.5  # m/s^2, process: unmodelled translational acceleration
    angular_accel: float = 1.0  # rad/s^2, process: unmodelled rotational acceleration
    gate: float = _DEFAULT.gate  # Mahalanobis distance beyond which a measurement is an impossible jump
    max_rejections: int = 5  # consecutive rejections after which the filter restarts from odometry


@dataclass(frozen=True)
class FilteredState:
    """The filter's estimate: state [x, y, theta, v, omega] and its covariance."""

    t: float
    x: float
    y: float
    theta: float
    v: float
    omega: float
    covariance: np.ndarray = field(repr=False, compare=False)
    accepted: bool = True  # False: the last measurement was gated out

    @property
    def vector(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta, self.v, self.omega])


def _residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Measurement minus prediction, the heading taken the short way round."""
    r = np.subtract(a, b, dtype=float)
    flat = r.reshape(-1)
    flat[2] = wrap_angle(flat[2].item())
    return r


_EYE = np.eye(5)  # H: the filter measures its whole state


def _identity(_x: np.ndarray) -> np.ndarray:
    return _EYE


def _measured(x: np.ndarray) -> np.ndarray:
    return x


def unicycle(x: float, y: float, th: float, v: float, w: float, dt: float) -> tuple[float, float, float, float, float]:
    """The filter's motion model: the state [x, y, theta, v, omega] after `dt` s at constant speeds."""
    return x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, wrap_angle(th + w * dt), v, w


class _UnicycleEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the unicycle motion model over a variable time step (its own predict and update:
    the package's estimate is filterpy's, not a copy of its equations)."""

    x: np.ndarray  # the state column [x, y, theta, v, omega] (set by filterpy's constructor)
    P: np.ndarray  # its covariance
    dt = 0.1

    def predict_x(self, u=0) -> None:
        x, y, th, v, w = self.x[:, 0].tolist()
        self.x = np.array(unicycle(x, y, th, v, w, self.dt)).reshape(5, 1)


class OdometryFilter:
    """A unicycle EKF over [x, y, theta, v, omega] fed by the SIP pose and wheel speeds.

    Call `update(odometry, t)` for each new SIP; `predict(t)` gives the estimate at a time with no
    new measurement. A measurement further than `noise.gate` (Mahalanobis) from the prediction is
    rejected as an impossible jump; after `noise.max_rejections` in a row the filter restarts from
    the odometry, so a real relocation is not rejected for ever.
    """

    def __init__(self, noise: FilterNoise = FilterNoise()) -> None:
        self.noise = noise
        self.rejected = 0
        self.restarts = 0
        self._streak = 0
        self._t: float | None = None
        self._ekf = _UnicycleEKF(dim_x=5, dim_z=5)
        self._ekf.R = np.diag(
            [noise.position**2, noise.position**2, noise.heading**2, noise.velocity**2, noise.turn_rate**2]
        )
        # the process noise's constant factors (white acceleration noise entering v and omega; a floor)
        self._accel_noise = np.array([noise.accel**2, noise.angular_accel**2])  # the diagonal of its covariance
        self._noise_floor = np.eye(5) * 1e-12
        self._r_inverse = 1.0 / np.diag(self._ekf.R)  # R is diagonal: the gate's bound y' R^-1 y

    @property
    def started(self) -> bool:
        return self._t is not None

    @property
    def time(self) -> float | None:
        """The instant its estimate is at (None before the first measurement); predicting it to this instant
        or an earlier one changes nothing."""
        return self._t

    def _start(self, z: np.ndarray, t: float) -> None:
        self._ekf.x = z.reshape(5, 1).copy()
        self._ekf.P = self._ekf.R.copy() * 4.0
        self._t = t
        self._streak = 0

    def _propagate(self, t: float) -> None:
        dt = max(t - (self._t if self._t is not None else t), 0.0)
        if dt == 0.0:
            return
        ekf = self._ekf
        th, v = float(ekf.x[2, 0]), float(ekf.x[3, 0])
        ekf.dt = dt
        sin, cos = math.sin(th), math.cos(th)
        # the motion model's Jacobian and how white acceleration noise entering v and omega moves the state: a
        # template's copy and its few terms set (numpy building them from nested lists was most of a predict)
        ekf.F = F = _EYE.copy()
        F[0, 2], F[0, 3], F[1, 2], F[1, 3], F[2, 4] = -v * sin * dt, cos * dt, v * cos * dt, sin * dt, dt
        g = np.zeros((5, 2))
        g[0, 0], g[1, 0], g[2, 1], g[3, 0], g[4, 1] = 0.5 * dt**2 * cos, 0.5 * dt**2 * sin, 0.5 * dt**2, dt, dt
        ekf.Q = (g * self._accel_noise) @ g.T + self._noise_floor  # G diag(noise) G': the product by a diagonal
        ekf.predict()
        self._t = t

    def update(self, odometry: Odometry, t: float) -> FilteredState:
        z = np.array([odometry.x, odometry.y, odometry.theta, odometry.v, odometry.omega])
        if self._t is None:
            self._start(z, t)
            return self._state(True)
        self._propagate(t)
        ekf = self._ekf
        if self._beyond_gate(_residual(z, ekf.x[:, 0])):
            self.rejected += 1
            self._streak += 1
            if self._streak >= self.noise.max_rejections:
                self.restarts += 1
                self._start(z, t)
                return self._state(True)
            return self._state(False)
        self._streak = 0
        ekf.update(z.reshape(5, 1), HJacobian=_identity, Hx=_measured, residual=_residual)
        ekf.x[2, 0] = wrap_angle(float(ekf.x[2, 0]))
        return self._state(True)

    def _beyond_gate(self, y: np.ndarray) -> bool:
        """Whether the residual `y` is further than the gate from the prediction: its Mahalanobis distance under
        S = P + R (H = I). P is a covariance, so S >= R and y' R^-1 y bounds y' S^-1 y from above: a residual
        inside the gate by that bound (with room for the solve's rounding) is inside it, and needs no solve."""
        gate = self.noise.gate
        if float((y * y) @ self._r_inverse) <= gate * gate * (1.0 - 1e-9):
            return False
        return math.sqrt(float(y @ np.linalg.solve(self._ekf.P + self._ekf.R, y))) > gate

    def predict(self, t: float) -> FilteredState:
        """The estimate propagated to `t` without a measurement."""
        if self._t is None:
            raise RuntimeError("the filter has no measurement yet")
        self._propagate(t)
        return self._state(True)

    def peek(self, t: float) -> tuple[float, float, float, float, float]:
        """(x, y, theta, v, omega) as `predict(t)` would give them (the same motion model), the filter left
        where it is: no step taken, nothing for a replay to redo."""
        if self._t is None:
            raise RuntimeError("the filter has no measurement yet")
        x, y, th, v, w = self._ekf.x[:, 0].tolist()
        dt = max(t - self._t, 0.0)
        return unicycle(x, y, th, v, w, dt) if dt > 0.0 else (x, y, th, v, w)

    def _state(self, accepted: bool) -> FilteredState:
        x, y, theta, v, omega = self._ekf.x[:, 0].tolist()
        return FilteredState(self._t or 0.0, x, y, theta, v, omega, self._ekf.P.copy(), accepted)


def filter_noise(f: FilterConfig) -> FilterNoise:
    """The filter's noise from the run config's `filter` block: each key to its own noise."""
    return FilterNoise(position=f.position_std, heading=f.heading_std, velocity=f.velocity_std,
                       turn_rate=f.turn_rate_std, gate=f.gate)
