"""Named reference trajectories `t -> (q0, p0, a0)`: position, velocity, acceleration of the formation's origin.

Every reference accepts a scalar time or an array of times (the result then has a leading time axis).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from controllers.errors import UnknownNameError
from controllers.graph import Array


class Reference(Protocol):
    """A trajectory the formation follows; `at(t)` gives `(q0, p0, a0)`, each `(..., 2)`."""

    def at(self, t: float | Array) -> tuple[Array, Array, Array]: ...

    def phase(self, t: float) -> str: ...  # the part of the path at t, for per-phase statistics


def _stack(x: Array, y: Array) -> Array:
    return np.stack(np.broadcast_arrays(x, y), axis=-1).astype(float)


def _pairs(q: tuple[float, float], p: tuple[float, float], a: tuple[float, float]) -> tuple[Array, Array, Array]:
    """`(q0, p0, a0)`, each (x, y) as a (2,) array: a reference at one time, as `at` on arrays gives it."""
    return np.array(q, dtype=float), np.array(p, dtype=float), np.array(a, dtype=float)


@dataclass(frozen=True)
class LineThenCircle:
    """OUR CHOICE for the paper's Section VI "velocity-varying reference that turns circular after step 350".

    The paper gives no formula. This one runs straight at `speed` along `heading` from `start` for
    `turn_time` seconds, then turns left on a circle of `radius` at the same speed. The circle is tangent
    to the line, so position and velocity are continuous; the acceleration steps from 0 to
    `speed**2 / radius` (centripetal). Defaults: 0.1 m/s for 35 s (350 steps at 10 Hz), then 1 m radius.
    """

    speed: float = 0.1
    turn_time: float = 35.0
    radius: float = 1.0
    start: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0

    def at(self, t: float | Array) -> tuple[Array, Array, Array]:
        if isinstance(t, float):
            return self._at_one(t)
        t = np.asarray(t, dtype=float)
        ch, sh = math.cos(self.heading), math.sin(self.heading)
        # Straight part (extended past turn_time, then masked).
        s = self.speed * np.minimum(t, self.turn_time)
        line_q = _stack(self.start[0] + s * ch, self.start[1] + s * sh)
        line_p = _stack(self.speed * ch + 0 * t, self.speed * sh + 0 * t)
        # Circle part: centre to the left of the turning point.
        turn = (self.start[0] + self.speed * self.turn_time * ch, self.start[1] + self.speed * self.turn_time * sh)
        centre = (turn[0] - self.radius * sh, turn[1] + self.radius * ch)
        phi = self.heading - math.pi / 2 + (self.speed / self.radius) * np.maximum(t - self.turn_time, 0.0)
        c, sn = np.cos(phi), np.sin(phi)
        circle_q = _stack(centre[0] + self.radius * c, centre[1] + self.radius * sn)
        circle_p = _stack(-self.speed * sn, self.speed * c)
        circle_a = _stack(-(self.speed**2 / self.radius) * c, -(self.speed**2 / self.radius) * sn)
        on_circle = (t >= self.turn_time)[..., None]
        q0 = np.where(on_circle, circle_q, line_q)
        p0 = np.where(on_circle, circle_p, line_p)
        a0 = np.where(on_circle, circle_a, 0.0 * circle_a)
        return q0, p0, a0

    def _at_one(self, t: float) -> tuple[Array, Array, Array]:
        """`at` for one time (the run loop's, every tick): the same sums and products on floats, the same
        numpy cosine and sine, a tenth of the numpy calls of the arrays' way."""
        ch, sh = math.cos(self.heading), math.sin(self.heading)
        s = self.speed * min(t, self.turn_time)
        turn = (self.start[0] + self.speed * self.turn_time * ch, self.start[1] + self.speed * self.turn_time * sh)
        centre = (turn[0] - self.radius * sh, turn[1] + self.radius * ch)
        phi = self.heading - math.pi / 2 + (self.speed / self.radius) * max(t - self.turn_time, 0.0)
        c, sn = float(np.cos(phi)), float(np.sin(phi))
        circle_a = (-(self.speed**2 / self.radius) * c, -(self.speed**2 / self.radius) * sn)
        if t >= self.turn_time:
            return _pairs((centre[0] + self.radius * c, centre[1] + self.radius * sn), (-self.speed * sn, self.speed * c),
                          circle_a)
        return _pairs((self.start[0] + s * ch, self.start[1] + s * sh), (self.speed * ch + 0 * t, self.speed * sh + 0 * t),
                      (0.0 * circle_a[0], 0.0 * circle_a[1]))

    def phase(self, t: float) -> str:
        """Which part of the path `t` is on: "straight" or "circle" (run statistics are kept per phase)."""
        return "circle" if t >= self.turn_time else "straight"


@dataclass(frozen=True)
class PaperSinusoid:
    """The Section V reference `q0 = (0.05 t, 20 sin(0.01 t))`, given by the paper."""

    def at(self, t: float | Array) -> tuple[Array, Array, Array]:
        if isinstance(t, float):  # one time, the run loop's: the same arithmetic on floats, numpy's sine and cosine
            sine, cosine = float(np.sin(0.01 * t)), float(np.cos(0.01 * t))
            return _pairs((0.05 * t, 20.0 * sine), (0.05 + 0 * t, 0.2 * cosine), (0 * t, -0.002 * sine))
        t = np.asarray(t, dtype=float)
        q0 = _stack(0.05 * t, 20.0 * np.sin(0.01 * t))
        p0 = _stack(0.05 + 0 * t, 0.2 * np.cos(0.01 * t))
        a0 = _stack(0 * t, -0.002 * np.sin(0.01 * t))
        return q0, p0, a0

    def phase(self, t: float) -> str:
        return "sinusoid"


REFERENCES: dict[str, Callable[..., Reference]] = {
    "line_then_circle": LineThenCircle,
    "paper_sinusoid": PaperSinusoid,
}


def make_reference(name: str, **params: Any) -> Reference:
    """The reference registered under `name`, built with `params` (see each class for its fields)."""
    if name not in REFERENCES:
        raise UnknownNameError("reference", name, sorted(REFERENCES))
    return REFERENCES[name](**params)
