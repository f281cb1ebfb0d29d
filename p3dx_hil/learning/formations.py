"""A formation from a number, for RL users who set `FormationEnv(robots=N)` in code rather than write a config.

For now one shape: a line of N embedded robots 1 m apart, to the right of the reference (robot 0 on it and the
only one pinned), started 1.5 m apart as the packaged two-robot experiment's (whose config `robots=2` gives
back exactly). Shapes in configs are another issue's.
"""

from __future__ import annotations

from dataclasses import replace

from p3dx_hil.config.robots import EMBEDDED, RobotEntry
from p3dx_hil.config.run import RunConfig, default_config

MAX_ROBOTS = 16  # the controller's graph and the observation grow as N^2


def line_formation(robots: int, base: RunConfig | None = None) -> RunConfig:
    """`base` (default: the packaged two-robot experiment) with `robots` embedded robots r0..r{N-1} in a line."""
    if isinstance(robots, bool) or not isinstance(robots, int) or not 1 <= robots <= MAX_ROBOTS:
        raise ValueError(f"FormationEnv(robots=...): {robots!r}, expected an integer in [1, {MAX_ROBOTS}]")
    base = default_config() if base is None else base
    entries = tuple(RobotEntry(name=f"r{i}", port=EMBEDDED, start_pose=(-1.0 if i else 0.0, -1.5 * i, 0.0),
                               offset=(0.0, -1.0 * i), pinned=i == 0) for i in range(robots))
    return replace(base, robots=entries, source=f"{base.source} (robots={robots}: a line)")
