"""The paper's two scenarios, looked up by name: the Section V simulation and the Section VI experiment."""

from __future__ import annotations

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
    """The scenario registered under `name`; an unknown name raises `UnknownNameError` listing the others."""
    if name not in SCENARIOS:
        raise UnknownNameError("scenario", name, sorted(SCENARIOS))
    return SCENARIOS[name]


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
