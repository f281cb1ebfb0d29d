"""What an agent may be told to do, checked before any robot moves: one line naming the agent and what was expected.

An action is `u_i`, the acceleration (m/s^2, world frame) of robot i's controlled point, shape (2,). A learner's
bug (a wrong shape, a list for the dict, a misspelt name) is refused whole, before the tick: no robot moves on a
step with a bad action, and the episode goes on as if the step was never asked. A non-finite value is not such
a bug but an output (a diverged network): it is taken, and the supervisor stops the robots on it, as on a
non-finite controller output.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from p3dx_hil.config.run import RunConfig


class BadAction(ValueError):
    """A step's actions are not a mapping of this env's agents to (2,) accelerations: nothing was sent."""


def action_bound(config: RunConfig) -> float:
    """The Box's half-width per axis (m/s^2): the acceleration that takes a standing robot's controlled point to
    the clamp's narrower speed (v_max ahead or w_max * look_ahead sideways) in one tick, at any heading
    (/ sqrt 2: a diagonal). Inside it a random action is rarely cut by the clamp; the clamp bounds every command
    anyway, inside the box or not (a policy's large correction is let through as far as the clamp allows)."""
    limits = config.limits
    return min(limits.v_max, limits.w_max * config.look_ahead) / config.dt / math.sqrt(2.0)


def check_actions(actions: Any, agents: Sequence[str], team: Sequence[str]) -> np.ndarray:
    """(N, 2) float actions in the team's order from `actions` ({agent: (2,)}; an agent left out gets zero),
    or a `BadAction` naming the agent and the shape expected."""
    if not isinstance(actions, Mapping):
        raise BadAction(f"FormationEnv.step: actions must be a dict {{agent: (2,) array}} of {list(agents)}, "
                        f"got {type(actions).__name__}")
    unknown = [a for a in actions if a not in agents]
    if unknown:
        raise BadAction(f"FormationEnv.step: actions[{unknown[0]!r}]: no such agent (agents: {', '.join(agents)})")
    u = np.zeros((len(team), 2))
    for i, name in enumerate(team):
        if name not in actions:
            continue
        value = actions[name]
        try:
            row = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise BadAction(f"FormationEnv.step: actions[{name!r}]: {_short(value)} is not numbers; expected shape (2,), "
                            "the controlled point's acceleration in m/s^2") from None
        if row.shape != (2,):
            raise BadAction(f"FormationEnv.step: actions[{name!r}]: shape {row.shape}, expected (2,) (the controlled "
                            "point's acceleration u_x, u_y in m/s^2)")
        u[i] = row
    return u


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
