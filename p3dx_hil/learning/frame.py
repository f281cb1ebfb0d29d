"""`render_mode="rgb_array"`: a top-down picture of the robots, the reference and the formation, what RL users make
videos of. Numpy only (no figure, no font): some 5-10 ms a frame, so render only the episodes you film.

Drawn on a light floor with a 1 m grid, in a view that holds every robot and every formation slot (and the
arena, if one is set), at least 4 m across: the arena's edge in grey, the reference (where robot 0's controlled
point should be) as a black cross, each robot's slot (the reference plus its offset) as a ring in its colour,
each robot as a disc of its 0.25 m radius in its colour with a white line to its controlled point.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from p3dx_hil.config.run import RunConfig
    from p3dx_hil.core.loop import Sensed

SIZE = 400  # pixels, square
ROBOT_RADIUS = 0.25  # m, a P3-DX's
COLOURS = np.array([(31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14), (23, 190, 207),
                    (227, 119, 194), (140, 86, 75)], dtype=np.uint8)


def draw(poses: Sequence[Sequence[float]], look_ahead: float, reference: Sequence[float] | np.ndarray | None,
         slots: Sequence[Sequence[float]], arena: tuple[float, float, float, float] | None = None,
         size: int = SIZE) -> np.ndarray:
    """(size, size, 3) uint8: robots at `poses` (x, y, theta; m, rad), `reference` (x, y) of the controlled
    points' path, `slots` (N, 2) where each robot's controlled point belongs."""
    poses_ = np.asarray(poses, float).reshape(-1, 3)
    slots_ = np.asarray(slots, float).reshape(-1, 2)
    points = [poses_[:, :2], slots_]
    if reference is not None:
        points.append(np.asarray(reference, float).reshape(1, 2))
    if arena is not None:
        points.append(np.array([arena[:2], arena[2:]], float))
    xy = np.concatenate(points)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    lo, hi = (xy.min(axis=0), xy.max(axis=0)) if len(xy) else (np.zeros(2), np.zeros(2))
    centre, span = (lo + hi) / 2, max(float(np.max(hi - lo)) + 2 * ROBOT_RADIUS + 1.0, 4.0)
    scale = size / span  # px per m
    frame = np.full((size, size, 3), 245, np.uint8)
    pix = (np.arange(size) + 0.5) / scale
    xs, ys = centre[0] - span / 2 + pix, centre[1] + span / 2 - pix  # image rows run down, y up
    grid = (np.abs(xs - np.round(xs))[None, :] < 0.5 / scale) | (np.abs(ys - np.round(ys))[:, None] < 0.5 / scale)
    frame[grid] = 225
    X, Y = np.meshgrid(xs, ys)
    if arena is not None:
        x0, y0, x1, y1 = arena
        m = 2 / scale  # the edge's width
        inside = (x0 <= X) & (x1 >= X) & (y0 <= Y) & (y1 >= Y)
        frame[inside & ~((x0 + m <= X) & (x1 - m >= X) & (y0 + m <= Y) & (y1 - m >= Y))] = 150
    for i, slot in enumerate(slots_):
        d = np.hypot(X - slot[0], Y - slot[1])
        frame[(d < 0.12) & (d > 0.12 - 3 / scale)] = COLOURS[i % len(COLOURS)]
    if reference is not None and np.all(np.isfinite(reference)):
        rx, ry = float(reference[0]), float(reference[1])
        cross = ((np.abs(X - rx) < 1.5 / scale) & (np.abs(Y - ry) < 0.15)) | \
                ((np.abs(Y - ry) < 1.5 / scale) & (np.abs(X - rx) < 0.15))
        frame[cross] = 20
    for i, (x, y, theta) in enumerate(poses_):
        if not np.isfinite([x, y, theta]).all():
            continue
        frame[np.hypot(X - x, Y - y) < ROBOT_RADIUS] = COLOURS[i % len(COLOURS)]
        along = np.linspace(0.0, look_ahead, max(int(look_ahead * scale), 2))
        cols = np.clip(((x + along * np.cos(theta)) - (centre[0] - span / 2)) * scale, 0, size - 1).astype(int)
        rows = np.clip(((centre[1] + span / 2) - (y + along * np.sin(theta))) * scale, 0, size - 1).astype(int)
        for dr in (-1, 0, 1):
            frame[np.clip(rows + dr, 0, size - 1), cols] = 255
    return frame


def render(mode: str, seen: Sensed, errors: np.ndarray, episode: int, config: RunConfig,
           arena: tuple[float, float, float, float] | None) -> str | np.ndarray:
    """`FormationEnv.render` of the tick `seen` (the team's local errors `errors`, (N, 4)): "ansi", one line;
    "rgb_array", the picture `draw` makes."""
    poses = [(r.x, r.y, r.theta) for r in seen.robots]
    reference = None if seen.control.reference is None else np.asarray(seen.control.reference[0], float)
    if mode == "ansi":
        error = float(np.linalg.norm(errors, axis=1).max()) if poses else 0.0
        at = ", ".join(f"{r.name} ({r.x:.2f}, {r.y:.2f})" for r in seen.robots)
        return f"episode {episode} step {seen.step - 1}: {at} m; largest |e_i| {error:.3f}"
    offsets = np.array([rc.offset for rc in config.robots], float)
    slots = offsets + (reference if reference is not None else np.full(2, np.nan))
    return draw(poses, config.look_ahead, reference, slots, arena)
