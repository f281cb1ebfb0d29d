"""Range graph, pinning and consensus weights of the formation (Section II of the paper).

Agents are rows: `adjacency[i, j] = 1` iff robots i and j are closer than the communication range.
A consensus weight matrix `W` is symmetric and doubly stochastic, so the gossip step `X <- W X`
keeps the agents' average and, on a connected graph, drives every row to it.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from controllers.errors import UnknownNameError

Array = NDArray[np.floating[Any]]  # float arrays (numpy types results of arithmetic as floating, not float64)


def range_adjacency(q: Array, comm_range: float) -> Array:
    """`a_ij = 1` iff `|q_i - q_j| < comm_range`, i != j; q is (N, 2), the result (N, N) floats."""
    diff = q[:, None, :] - q[None, :, :]
    dist2 = np.add.reduce(diff * diff, axis=-1)  # einsum's sums of two squares, without its dispatch
    adjacency = (dist2 < comm_range * comm_range).astype(float)
    adjacency.flat[:: len(q) + 1] = 0.0  # the diagonal (np.fill_diagonal's way, without its checks)
    return adjacency


def effective_pinning(adjacency: Array, pinning: Array) -> Array:
    """Scenario pinning `b_i`, plus `b_i = 1` for a robot with no neighbour (it must see the reference)."""
    return np.maximum(np.asarray(pinning, dtype=float), adjacency.sum(axis=1) == 0)


def pinned_laplacian(adjacency: Array, pinning: Array) -> Array:
    """`M = L + B`: the matrix mapping stacked states to stacked local errors (eq. 3)."""
    return np.diag(adjacency.sum(axis=1) + pinning) - adjacency


class ConsensusWeights(Protocol):
    """A rule turning an adjacency matrix into a doubly stochastic gossip matrix."""

    def __call__(self, adjacency: Array) -> Array: ...


class MaxDegreeWeights:
    """`w_ij = a_ij / (d_max + 1)`, `w_ii = 1 - d_i / (d_max + 1)`: all `1/N` on a complete graph."""

    def __call__(self, adjacency: Array) -> Array:
        degree = adjacency.sum(axis=1)
        weights = adjacency / (degree.max() + 1.0)
        np.fill_diagonal(weights, 1.0 - degree / (degree.max() + 1.0))
        return weights


class MetropolisHastingsWeights:
    """`w_ij = a_ij / (1 + max(d_i, d_j))`, `w_ii = 1 - sum_j w_ij`: uses only the two ends' degrees."""

    def __call__(self, adjacency: Array) -> Array:
        degree = adjacency.sum(axis=1)
        weights = adjacency / (1.0 + np.maximum(degree[:, None], degree[None, :]))
        np.fill_diagonal(weights, 1.0 - weights.sum(axis=1))
        return weights


WEIGHTINGS: dict[str, type[ConsensusWeights]] = {
    "max_degree": MaxDegreeWeights,
    "metropolis_hastings": MetropolisHastingsWeights,
}


def consensus_weights(name: str) -> ConsensusWeights:
    """The weighting rule registered under `name`."""
    if name not in WEIGHTINGS:
        raise UnknownNameError("consensus weighting", name, sorted(WEIGHTINGS))
    return WEIGHTINGS[name]()


def gossip(weights: Array, consensus: Array) -> Array:
    """One consensus step (eq. 15): every agent's row of `weights` becomes its neighbourhood average,
    weighted by the (N, N) `consensus` weights (a rule's output, as `GraphTerms.consensus`)."""
    return consensus.dot(weights)


def disagreement(values: Array) -> float:
    """`max_ij |X_i - X_j|` over agents (rows), the largest entry-wise spread."""
    return float(np.max(values.max(axis=0) - values.min(axis=0)))
