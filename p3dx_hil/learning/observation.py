"""What an agent of the environment sees: its observation (its own local error, then each other robot's if it is
a neighbour on the range graph now) and, on one laptop of several, what the other agents said."""

from __future__ import annotations

import numpy as np

from controllers.experience import Heard
from p3dx_hil.agents.transport import AgentMessage


def observations(errors: np.ndarray, adjacency: np.ndarray | None) -> np.ndarray:
    """Every agent's observation (N, 4 + 5 (N - 1)) from the local errors (N, 4) and the graph (N, N)."""
    n = errors.shape[0]
    linked = np.ones((n, n)) - np.eye(n) if adjacency is None else np.asarray(adjacency, float)
    rows = []
    for i in range(n):
        others = [np.concatenate([[linked[i, j]], errors[j] * linked[i, j]]) for j in range(n) if j != i]
        rows.append(np.concatenate([errors[i], *others]))
    return np.asarray(rows, dtype=np.float32)


def heard_of(message: AgentMessage) -> Heard:
    """What a learner needs of a peer's message of one tick."""
    return Heard(np.array(message.error), np.array(message.action),
                 None if message.weights is None else np.array(message.weights), message.seq, message.clamped,
                 message.updated, (message.state[0], message.state[1], message.state[2]),
                 None if message.reference_acceleration is None else np.array(message.reference_acceleration))
