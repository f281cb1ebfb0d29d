"""The paper's two scenarios, looked up by name: the Section V simulation and the Section VI experiment; and
formations of any size by shape (`shape_scenario`, names like `wedge_8`)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from controllers.errors import UnknownNameError
from controllers.formation import Formation
from controllers.graph import Array
from controllers.reference import Reference, make_reference


@dataclass(frozen=True)
class Scenario:
    """A formation task: nominal starts, formation, episode length (steps at `dt`) and reference by name."""

    name: str
    starts: tuple[tuple[float, float], ...]
    formation: Formation
    steps: int
    reference_name: str
    dt: float = 0.1

    @property
    def size(self) -> int:
        return self.formation.size

    @property
    def start_array(self) -> Array:
        return np.asarray(self.starts, dtype=float)

    def reference(self) -> Reference:
        return make_reference(self.reference_name)


SCENARIOS: dict[str, Scenario] = {
    "four_robot_sim": Scenario(
        name="four_robot_sim",
        starts=((-3.0, -3.0), (3.0, -1.0), (0.0, 0.0), (-1.0, 3.0)),
        formation=Formation(
            offsets=((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)),
            pinning=(1.0, 0.0, 0.0, 0.0),
            comm_range=5.0,
        ),
        steps=300,
        reference_name="paper_sinusoid",
    ),
    "two_robot_1m": Scenario(
        name="two_robot_1m",
        starts=((0.0, 0.0), (-1.0, -1.5)),
        formation=Formation(offsets=((0.0, 0.0), (0.0, -1.0)), pinning=(1.0, 0.0), comm_range=5.0),
        steps=500,
        reference_name="line_then_circle",
    ),
}


def get_scenario(name: str) -> Scenario:
    """The scenario registered under `name`, or the shape a name like `wedge_8` names (`shape_scenario`); an unknown
    name raises `UnknownNameError` listing the others."""
    if name in SCENARIOS:
        return SCENARIOS[name]
    shaped = parse_shape_name(name)
    if shaped is None:
        raise UnknownNameError("scenario", name, [*sorted(SCENARIOS), "<shape>_<N>[_s<spacing>][_r<range>] (shape: "
                                                 + ", ".join(SHAPES) + ")"])
    return shaped


def sample_initial_states(
    rng: np.random.Generator,
    scenario: Scenario,
    spread: float = 0.5,
    max_speed: float = 0.4,
    max_heading: float = np.pi / 4,
    samples: int | None = None,
) -> tuple[Array, Array]:
    """Episode starts: nominal + U(-spread, spread) per axis, speed U(-max_speed, max_speed) at heading
    U(-max_heading, max_heading). Shapes (N, 2), or (samples, N, 2) if `samples` is given."""
    shape = (scenario.size,) if samples is None else (samples, scenario.size)
    q = scenario.start_array + rng.uniform(-spread, spread, (*shape, 2))
    speed = rng.uniform(-max_speed, max_speed, shape)
    heading = rng.uniform(-max_heading, max_heading, shape)
    p = np.stack([speed * np.cos(heading), speed * np.sin(heading)], axis=-1)
    return q, p


def ring_scenario(size: int, spacing: float = 3.0, steps: int = 300) -> Scenario:
    """`size` robots on a circle `spacing` apart (a ring graph for large `size` at a 5 m range), robot 0 pinned.

    Not from the paper: used to measure how training scales with the number of robots.
    """
    radius = spacing / (2.0 * np.sin(np.pi / size)) if size > 1 else 0.0
    angle = 2.0 * np.pi * np.arange(size) / size
    offsets = tuple((float(radius * np.cos(a)), float(radius * np.sin(a))) for a in angle)
    return Scenario(
        name=f"ring_{size}",
        starts=offsets,
        formation=Formation(offsets=offsets, pinning=(1.0,) + (0.0,) * (size - 1), comm_range=5.0),
        steps=steps,
        reference_name="paper_sinusoid",
    )


# Formations by shape: `shape_scenario("wedge", 8)`, also reached by name (`get_scenario("wedge_8")`) so a trained
# actor's metadata names it as it names a shipped scenario.
SHAPES = ("line", "column", "wedge", "ring", "grid")
SHAPE_SPACING = 2.0  # m between neighbours: the Section V square's side
RANGE_PER_SPACING = 2.5  # default range = 2.5 x spacing: the paper's 5 m at its 2 m
START_SCALE = 1.25  # the starts: the formation spread 1.25 x about its centre, so every robot has a way to go
ROBOTS_PER_PIN = 4  # the paper's square: one pinned robot of four (`pinned_robots`)
MAX_SHAPE_ROBOTS = 100  # what one process emulates on time (benchmarks/bench_emulator.py)
_SHAPE_NAME = re.compile(r"(" + "|".join(SHAPES) + r")_(\d+)(?:_s(\d+(?:\.\d+)?))?(?:_r(\d+(?:\.\d+)?))?")


class ShapeError(ValueError):
    """A shape that cannot be a formation; `key` is the shape's field at fault, `allowed` what would do."""

    def __init__(self, key: str, found: object, allowed: str) -> None:
        self.key, self.found, self.allowed = key, found, allowed
        super().__init__(f"{key}: found {found!r}, allowed {allowed}")


def shape_offsets(shape: str, size: int, spacing: float) -> Array:
    """(size, 2) offsets of `shape`, neighbours `spacing` apart, centred on the formation's centroid (the point the
    reference drives). World axes: a line is abreast along y, a column one behind another along x, a wedge a V
    opening towards -x with robot 0 at its tip, a ring a circle, a grid rows of ceil(sqrt(size)) along y."""
    i = np.arange(size, dtype=float)
    if shape == "line":
        points = np.stack([np.zeros(size), -i * spacing], axis=1)
    elif shape == "column":
        points = np.stack([-i * spacing, np.zeros(size)], axis=1)
    elif shape == "wedge":
        rank = np.ceil(i / 2.0)  # 0, 1, 1, 2, 2, ...: robots 2k-1 (left) and 2k (right) on the k-th rank
        side = np.where(i % 2 == 1, 1.0, -1.0)
        points = np.stack([-rank, side * rank], axis=1) * spacing / math.sqrt(2.0)
    elif shape == "ring":
        radius = spacing / (2.0 * math.sin(math.pi / size))
        angle = 2.0 * np.pi * i / size
        points = radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    elif shape == "grid":
        columns = math.ceil(math.sqrt(size))
        points = np.stack([-(i // columns), -(i % columns)], axis=1) * spacing
    else:
        raise ShapeError("shape", shape, "one of " + ", ".join(SHAPES))
    return np.round(points - points.mean(axis=0), 9) + 0.0  # + 0.0: no -0.0 in a config's offsets


def bottleneck(points: Array) -> float:
    """The longest link a range graph of `points` needs to be connected: the longest edge of their minimum
    spanning tree (Prim's, O(N^2)). A range above it connects every robot."""
    n = len(points)
    if n < 2:
        return 0.0
    dist = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    reached, best, longest = np.zeros(n, bool), dist[0].copy(), 0.0
    reached[0] = True
    for _ in range(n - 1):
        j = int(np.argmin(np.where(reached, np.inf, best)))
        longest = max(longest, float(best[j]))
        reached[j] = True
        best = np.minimum(best, dist[j])
    return longest


def pinned_robots(offsets: Array) -> list[int]:
    """One robot in ROBOTS_PER_PIN pinned, spread out: the one nearest the centre, then each time the one farthest
    from those pinned. The slowest mode of the pinned Laplacian (how fast the team as a whole follows the
    reference) then stays near the Section V square's 0.21 at any N (0.19-0.23 for every shape, N = 8..64), where
    one pin alone lets it fall as 1/N (0.10 at 8 robots: a trained gain damps it at 0.14 and the team weaves
    ~1 rad in a growing 20 s cycle, 13 cm RMS separation error on the 8-robot wedge)."""
    chosen = [int(np.argmin(np.linalg.norm(offsets, axis=1)))]
    while len(chosen) < math.ceil(len(offsets) / ROBOTS_PER_PIN):
        nearest = np.min(np.linalg.norm(offsets[:, None] - offsets[chosen][None], axis=-1), axis=1)
        chosen.append(int(np.argmax(nearest)))
    return sorted(chosen)


def shape_name(shape: str, size: int, spacing: float = SHAPE_SPACING, comm_range: float | None = None) -> str:
    """`wedge_8`; a spacing or a range other than the defaults is named: `wedge_8_s1.5`, `wedge_8_s1.5_r4`."""
    name = f"{shape}_{size}" + ("" if spacing == SHAPE_SPACING else f"_s{spacing:g}")
    return name + ("" if comm_range is None or comm_range == RANGE_PER_SPACING * spacing else f"_r{comm_range:g}")


def shape_scenario(
    shape: str, size: int, spacing: float = SHAPE_SPACING, comm_range: float | None = None, steps: int = 300
) -> Scenario:
    """`size` robots in `shape`, `spacing` m between neighbours, talking within `comm_range` (default 2.5 x spacing),
    one robot in four pinned, spread out (`pinned_robots`), starting 1.25 x spread
    about the centre. Section V's reference and episode (paper_sinusoid, 300 steps). `ShapeError` names the field
    of a shape that cannot work: fewer than 2 robots, a spacing <= 0, a range that leaves a robot unheard."""
    if shape not in SHAPES:
        raise ShapeError("shape", shape, "one of " + ", ".join(SHAPES))
    if isinstance(size, bool) or not isinstance(size, int) or not 2 <= size <= MAX_SHAPE_ROBOTS:
        raise ShapeError("robots", size, f"an integer in [2, {MAX_SHAPE_ROBOTS}]")
    if not (isinstance(spacing, (int, float)) and math.isfinite(spacing) and spacing > 0):
        raise ShapeError("spacing", spacing, "a number > 0 (m between neighbours)")
    comm_range = RANGE_PER_SPACING * spacing if comm_range is None else comm_range
    offsets = shape_offsets(shape, size, float(spacing))
    starts = START_SCALE * offsets
    need = bottleneck(starts)  # the starts are the sparser: their graph needs the longer links
    if not (math.isfinite(comm_range) and comm_range > need):
        raise ShapeError("range", comm_range, f"a range above {need:.4g} m (the longest link the {shape}'s starts, "
                                              f"{START_SCALE:g} x spread, need to connect every robot)")
    pinned = pinned_robots(offsets)
    return Scenario(
        name=shape_name(shape, size, float(spacing), comm_range),
        starts=tuple((float(x), float(y)) for x, y in starts),
        formation=Formation(
            offsets=tuple((float(x), float(y)) for x, y in offsets),
            pinning=tuple(1.0 if i in pinned else 0.0 for i in range(size)),
            comm_range=float(comm_range),
        ),
        steps=steps,
        reference_name="paper_sinusoid",
    )


def parse_shape_name(name: str) -> Scenario | None:
    """The shape scenario a name like `wedge_8` or `line_16_s1.5_r4` names, or None if it names none."""
    match = _SHAPE_NAME.fullmatch(name)
    if match is None:
        return None
    shape, size, spacing, comm_range = match.groups()
    try:
        scenario = shape_scenario(shape, int(size), float(spacing) if spacing else SHAPE_SPACING,
                                  float(comm_range) if comm_range else None)
    except ShapeError:
        return None
    return scenario if scenario.name == name else None  # one name per scenario: `wedge_8_s2` is `wedge_8`
