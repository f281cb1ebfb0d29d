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
    a = linked[:, :, None]
    heard = np.concatenate([a, errors[None, :, :] * a], axis=2)  # (N, N, 5): row i, column j: (a_ij, a_ij e_j)
    others = heard[~np.eye(n, dtype=bool)].reshape(n, 5 * (n - 1))  # each row's j != i, in order
    return np.concatenate([errors, others], axis=1).astype(np.float32)


def heard_of(message: AgentMessage) -> Heard:
    """What a learner needs of a peer's message of one tick."""
    return Heard(np.array(message.error), np.array(message.action),
                 None if message.weights is None else np.array(message.weights), message.seq, message.clamped,
                 message.updated, (message.state[0], message.state[1], message.state[2]),
                 None if message.reference_acceleration is None else np.array(message.reference_acceleration))
