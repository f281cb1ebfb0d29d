"""One learning step of the consensus actor-critic, for any team that knows its errors: the same code
trains on the error model (`controllers.training.train`) and learns on robots from measured transitions.

Rows are agents; `weights` rows are `[W_c,i | W_a,i]` (critic, then actor, `basis.size` each). Per tick:

    terms = GraphTerms.of(adjacency, pinning)            # again whenever the graph changes
    gains = StepGains.at_episode(k, dt)                  # once per episode k
    u = policy_actions(basis, weights, e)                # each actor on its own error, no excitation
    weights = gossip(local_update(basis, weights, e, u, p_rate, terms, gains), terms.consensus)

with `e` the (N, 4) local errors (eq. 3) and `p_rate` the (N, 2) rate of their velocity part. The
recipe (erratum 3) builds `p_rate` from the policy actions, not from the applied (excited) ones nor from
finite differences of `e`, which diverge at larger excitation: `p_rate = terms.laplacian @ u - b a0(t)`,
`b` the pinning, `a0` the reference acceleration. A learner on robots passes the same.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.actor_critic import Basis
from controllers.graph import (
    Array,
    ConsensusWeights,
    consensus_weights,
    effective_pinning,
    gossip,
    pinned_laplacian,
)

__all__ = [
    "PAPER_COST", "CostWeights", "GraphCache", "GraphTerms", "StepGains",
    "gossip", "local_update", "policy_actions", "stage_cost",
]

_ONES2 = np.ones(2)
_POWERS = np.array([1.0, 2.0])  # norm -> [norm, norm^2]


@dataclass(frozen=True)
class CostWeights:
    """The weights of the cost rate `r_i = q |e_i|^2 + R_ii |u_i|^2 + R_ij sum_j a_ij |u_j|^2` (eq. 5)."""

    q_weight: float = 1.0
    r_self: float = 1.0
    r_neighbour: float = 0.3


# The paper's cost (Q = I, R_ii = 1, R_ij = 0.3): the one every ratio to LQR is measured in unless a config says otherwise.
PAPER_COST = CostWeights()


@dataclass(frozen=True)
class GraphTerms:
    """What a learning step needs of the communication graph; build it with `GraphTerms.of` from what the
    robots measure (who is in range of whom, who sees the reference) whenever that changes."""

    adjacency: Array  # (N, N) a_ij in {0, 1}, symmetric, zero diagonal
    pinning: Array  # (N,) b_i, isolated agents included (they must see the reference)
    laplacian: Array  # (N, N) M = L + B: stacked states -> local errors (eq. 3)
    consensus: Array  # (N, N) doubly stochastic gossip weights w_ij
    coupling: Array  # (N, N) w_ii / R_ii on the diagonal, w_ij a_ij R_ij / R_jj^2 off it: mixes the D_j
    error_weights: Array  # (4,) q: the cost of |e_i|^2 in r_i
    effort_weights: Array  # (N, N) R_ii I + R_ij A: the cost of everyone's |u_j|^2 in r_i
    mixing: Array = field(repr=False)  # (2N, N) rows coupling_i, effort_i interleaved: both mixes in one product
    units: Array = field(repr=False)  # (N, 3) [1, w_ii, q]: constants of the batched step

    @classmethod
    def of(
        cls, adjacency: Array, pinning: Array, weighting: str | ConsensusWeights = "max_degree",
        cost: CostWeights = PAPER_COST,
    ) -> GraphTerms:
        """The terms of the graph `adjacency` with scenario pinning `pinning` (0/1 per agent), gossip weights
        by the rule `weighting` (a name of `controllers.graph.WEIGHTINGS` or a rule) and the cost `cost`
        the agents learn on (its `R_ii`, `R_ij` weigh both the stage cost and the actor's step)."""
        adjacency = np.asarray(adjacency, dtype=float)
        rule = consensus_weights(weighting) if isinstance(weighting, str) else weighting
        pinning = effective_pinning(adjacency, pinning)
        consensus = rule(adjacency)
        self_weight = np.diag(consensus).copy()
        coupling = consensus * adjacency * (cost.r_neighbour / cost.r_self**2)
        coupling[np.diag_indices_from(coupling)] = self_weight / cost.r_self
        effort = cost.r_self * np.eye(len(adjacency)) + cost.r_neighbour * adjacency
        return cls(
            adjacency, pinning, pinned_laplacian(adjacency, pinning), consensus, coupling,
            error_weights=np.full(4, cost.q_weight), effort_weights=effort,
            mixing=np.stack([coupling, effort], axis=1).reshape(-1, len(adjacency)),
            units=np.stack([np.ones_like(self_weight), self_weight, np.full_like(self_weight, cost.q_weight)], axis=1),
        )


class GraphCache:
    """`GraphTerms.of` a measured graph, built again only when the graph or the pinning changes (from tick to
    tick a robot team's rarely does, and the terms cost a consensus rule and a few matrices)."""

    def __init__(self, weighting: str | ConsensusWeights = "max_degree", cost: CostWeights = PAPER_COST) -> None:
        self.weighting, self.cost = weighting, cost
        self._key = b""
        self._terms: GraphTerms | None = None

    def __call__(self, adjacency: Array, pinning: Array) -> GraphTerms:
        adjacency, pinning = np.asarray(adjacency, dtype=float), np.asarray(pinning, dtype=float)
        key = adjacency.tobytes() + pinning.tobytes()
        if self._terms is None or key != self._key:
            self._terms, self._key = GraphTerms.of(adjacency, pinning, self.weighting, self.cost), key
        return self._terms


@dataclass(frozen=True)
class StepGains:
    """The step sizes of one episode: `critic` = s_k alpha1 dt, `actor` = s_k alpha2 dt, `pull` = F2."""

    critic: float
    actor: float
    pull: float = 1.0
    _held: dict[int, tuple[Array, Array]] = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def at_episode(
        cls, episode: int, dt: float, critic_rate: float = 2.0, actor_rate: float = 0.5, actor_pull: float = 1.0,
        rate_decay: float = 0.05,
    ) -> StepGains:
        """The recipe's decaying gains at episode `episode` (from 0): s_k = 1 / (1 + rate_decay k)."""
        step = dt / (1.0 + rate_decay * episode)
        return cls(step * critic_rate, step * actor_rate, actor_pull)

    def matrices(self, size: int) -> tuple[Array, Array]:
        """`(pull, spread)` for `size` features: the step's linear part `W_a -= g_a F2 (W_a - W_c)` on rows
        `[W_c | W_a]`, and the (2, 2F) map of `[delta/n, sigma'W_c/n^2]` onto the critic and actor steps; made once
        per episode and size (asked for every tick: a dict lookup, not a cache keyed on four arguments)."""
        held = self._held.get(size)
        if held is None:
            held = self._held[size] = _step_matrices(self.critic, self.actor, self.pull, size)
        return held


def _step_matrices(critic: float, actor: float, pull: float, size: int) -> tuple[Array, Array]:
    eye, zero, g = np.eye(size), np.zeros((size, size)), actor * pull
    spread = np.zeros((2, 2 * size))
    spread[0, :size], spread[1, size:] = -critic, 0.25 * actor
    return np.block([[eye, g * eye], [zero, (1.0 - g) * eye]]), spread


def policy_actions(basis: Basis, weights: Array, e: Array, r_self: float = 1.0) -> Array:
    """(N, 2) `u_i = -1/2 R_ii^-1 B' grad_phi(e_i)' W_a,i` (eq. 9): each agent's actor on its own error."""
    u = basis.policy(e, weights)
    return u if r_self == 1.0 else u / r_self


def stage_cost(e: Array, u: Array, terms: GraphTerms) -> Array:
    """(N,) cost rates `r_i = q |e_i|^2 + R_ii |u_i|^2 + R_ij sum_j a_ij |u_j|^2` (eq. 5) in the weights
    `terms` was built with. `u` are the actions the critic is judged on: the policy actions in the recipe."""
    return (e * e).dot(terms.error_weights) + terms.effort_weights.dot((u * u).dot(_ONES2))


def local_update(
    basis: Basis, weights: Array, e: Array, u: Array, p_rate: Array, terms: GraphTerms, gains: StepGains
) -> Array:
    """One critic and one actor step of every agent (Theorem 1), before gossip: the new (N, 2F) weights.

    Critic, normalised LMS (eq. 16): `W_c,i -= g_c w_ii sigma_i delta_i / n_i`, with `sigma_i = grad_phi(e_i)
    [e_p,i; p_rate_i]`, `delta_i = r_i + W_c,i' sigma_i`, `n_i = 1 + |sigma_i|^2` and `r_i` the `stage_cost`
    of `e` and the policy actions `u`. Actor (Vamvoudakis-Lewis): `W_a,i -= g_a [F2 (W_a,i - W_c,i) - 1/4
    (sum_j coupling_ij D_j) W_a,i (sigma_i' W_c,i) / n_i^2]`, `D_j = grad_phi_j B R_jj^-1 B' grad_phi_j'`.
    `terms` is the graph's and `gains` the episode's; every argument is a measured or a fixed quantity, nothing
    of a model. A handful of batched products, the cost and both mixes over agents fused into them: a step
    on tiny arrays costs numpy calls, not arithmetic.
    """
    pull, spread = gains.matrices(basis.size)
    regressor = basis.regressor(e, p_rate, u)
    mixed = terms.mixing.dot(basis.outer_terms(e, regressor)).reshape(len(e), -1)  # [coupled | effort] per agent
    step = basis.step_terms(regressor, mixed, weights, terms.units)
    width = 2 * basis.size
    scales = step[:, width : width + 2] / step[:, width + 2 :] ** _POWERS  # [delta/n, sigma'W_c/n^2]
    return weights.dot(pull) + step[:, :width] * scales.dot(spread)
