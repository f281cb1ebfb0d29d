"""One learning step of the consensus actor-critic, for any team that knows its errors: the same code
trains on the error model (`controllers.training.train`) and learns on robots from measured transitions.

`weights` are `[W_c,i | W_a,i]` per agent (critic, then actor, `basis.size` each). Per tick:

    step = ConsensusStep(basis, agents)                  # once
    step.use(GraphTerms.of(adjacency, pinning))          # again whenever the graph changes
    step.at(StepGains.at_episode(k, dt))                 # once per episode k
    u = step.policy(e)                                   # each actor on its own error, no excitation
    step.update(e, u, p_rate)                            # the local steps, then the gossip: step.weights

with `e` the (N, 4) local errors (eq. 3) and `p_rate` the (N, 2) rate of their velocity part. The
recipe (erratum 3) builds `p_rate` from the policy actions, not from the applied (excited) ones nor from
finite differences of `e`, which diverge at larger excitation: `p_rate = terms.laplacian @ u - b a0(t)`,
`b` the pinning, `a0` the reference acceleration. A learner on robots passes the same.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.actor_critic import Basis
from controllers.graph import (
    Array,
    ConsensusWeights,
    consensus_weights,
    effective_pinning,
    pinned_laplacian,
)

__all__ = [
    "PAPER_COST", "ConsensusStep", "CostWeights", "GraphCache", "GraphTerms", "StepGains", "policy_actions",
    "stage_cost",
]

_ONES2 = np.ones(2)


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

    @classmethod
    def at_episode(
        cls, episode: int, dt: float, critic_rate: float = 2.0, actor_rate: float = 0.5, actor_pull: float = 1.0,
        rate_decay: float = 0.05,
    ) -> StepGains:
        """The recipe's decaying gains at episode `episode` (from 0): s_k = 1 / (1 + rate_decay k)."""
        step = dt / (1.0 + rate_decay * episode)
        return cls(step * critic_rate, step * actor_rate, actor_pull)


def policy_actions(basis: Basis, weights: Array, e: Array, r_self: float = 1.0) -> Array:
    """(N, 2) `u_i = -1/2 R_ii^-1 B' grad_phi(e_i)' W_a,i` (eq. 9): each agent's actor on its own error."""
    u = basis.policy(e, weights)
    return u if r_self == 1.0 else u / r_self


def stage_cost(e: Array, u: Array, terms: GraphTerms) -> Array:
    """(N,) cost rates `r_i = q |e_i|^2 + R_ii |u_i|^2 + R_ij sum_j a_ij |u_j|^2` (eq. 5) in the weights
    `terms` was built with. `u` are the actions the critic is judged on: the policy actions in the recipe."""
    return (e * e).dot(terms.error_weights) + terms.effort_weights.dot((u * u).dot(_ONES2))


@dataclass(frozen=True)
class _Products:
    """Sums of products of pairs of a block's rows: `out = combine . (x[left] * x[right])`, a take, a multiply
    and a matrix product whatever the basis (on tiny arrays numpy's cost is per call)."""

    rows: Array  # (2P,) the left factors' rows, then the right factors'
    combine: tuple[Array, ...]  # (outputs, P) per coefficient tensor given

    @property
    def pairs(self) -> int:
        return len(self.rows) // 2


def _products(*coefficients: Array) -> _Products:
    """The pairs and their factors of `out_o = sum_ab C[o, a, b] x_a x_b`, for tensors C sharing one set of pairs."""
    upper = [np.triu(c + c.transpose(0, 2, 1)) - np.einsum("oaa->oa", c)[:, :, None] * np.eye(c.shape[1]) for c in coefficients]
    left, right = np.nonzero(np.any([u != 0 for u in upper], axis=(0, 1)))
    return _Products(np.concatenate([left, right]), tuple(u[:, left, right] for u in upper))


class _Layout:
    """Named row blocks of a workspace, in order: `rows` (name, height) pairs."""

    def __init__(self, rows: list[tuple[str, int]]) -> None:
        self.start: dict[str, int] = {}
        at = 0
        for name, height in rows:
            self.start[name], at = at, at + height
        self.size = at
        self.height = dict(rows)

    def span(self, first: str, last: str) -> slice:
        return slice(self.start[first], self.start[last] + self.height[last])


class ConsensusStep:
    """The learning step of a team of `agents` agents on `basis` (Theorem 1's local step, then the gossip of
    eq. 15), compiled once into a fixed list of numpy calls on one preallocated workspace: quantities are
    rows, agents columns, every block a view. `act()` is three calls and `learn()` fourteen whatever the basis and the team
    (numpy's cost on tiny arrays is per call, not per multiply-add; `train` runs 100,000 steps).

    Per tick: `errors`/`rates`/`actions` (views: (4|2|2, N)) hold e, p_rate and u; `act()` writes the actors'
    u from e; `learn()` steps and gossips the weights. `update(e, u, p_rate)` and `policy(e)` do the same on
    (N, k) arrays. `use(terms)` on every graph change, `at(gains)` once per episode. A caller's `lead` rows
    come first and are moved by the caller with `moving` (`train` keeps the error model's state there).

    The local step, per agent: critic, normalised LMS (eq. 16), `W_c -= g_c w_ii sigma delta / n` with
    `sigma = grad_phi(e) [e_p; p_rate]`, `delta = r + W_c' sigma`, `n = 1 + |sigma|^2` and `r` the
    `stage_cost` of `e` and the policy actions; actor (Vamvoudakis-Lewis), `W_a -= g_a [F2 (W_a - W_c) - 1/4
    (sum_j coupling_ij D_j) W_a (sigma' W_c) / n^2]`, `D_j = grad_phi_p,j grad_phi_p,j'`. Every input is a
    measured or a fixed quantity, nothing of a model.
    """

    def __init__(self, basis: Basis, agents: int, r_self: float = 1.0, lead: int = 0) -> None:
        f, forms = basis.size, basis.forms
        d_pairs = [(a, b) for a in range(f) for b in range(a, f) if np.any(_d_entry(forms, a, b))]
        k = len(d_pairs)
        layout = _Layout([
            ("lead", lead), ("e", 4), ("rate", 2), ("u", 2), ("sigma", f), ("ee", 1), ("uu", 1), ("d", k),
            ("d_mixed", k), ("effort", 1), ("critic", f), ("actor", f), ("one", 1), ("w_ii", 1), ("q", 1),
        ])
        ws = np.zeros((layout.size, agents))

        def rows(first: str, last: str | None = None) -> Array:
            return ws[layout.span(first, last or first)]

        self.lead, self.moving = rows("lead"), rows("lead", "u")
        self.errors, self.rates, self.actions = rows("e"), rows("rate"), rows("u")
        self._weights, self._w_ii, self._q = rows("critic", "actor"), rows("w_ii"), rows("q")
        rows("one")[...] = 1.0
        # The graph and the gains live in arrays the calls hold: `use` and `at` write into them.
        self.laplacian_t, self._consensus_t, self._coupling_t, self._effort_t = (np.eye(agents) for _ in range(4))
        self._step_tables = _step_products(layout, d_pairs, f)
        self._step_combine = self._step_tables.combine[0].copy()
        step = np.zeros((4 * f + 4, agents))  # [pulled W | w_ii sigma | D_mix W_a | delta' | sw' | n | n]
        scaled, n = step[4 * f : 4 * f + 2], step[4 * f + 2 :]
        halves, self._local = np.repeat([4 * f, 4 * f + 1], f), np.zeros((2 * f, agents))
        self._act = _products_calls(_policy_products(forms, layout, r_self), rows("e", "actor"), self.actions)
        self._learn: list[_Call] = [
            *_products_calls(_regressor_products(forms, layout, d_pairs), rows("e", "u"), rows("sigma", "d")),
            (np.ndarray.dot, (rows("d"), self._coupling_t, rows("d_mixed"))),
            (np.ndarray.dot, (rows("uu"), self._effort_t, rows("effort"))),
            *_products_calls(self._step_tables, rows("sigma", "q"), step, self._step_combine),
            (np.divide, (scaled, n, scaled)),  # [-g_c delta / n, g_a sigma'W_c / (4 n)]
            (np.divide, (scaled[1:], n[1:], scaled[1:])),  # ... and / n again
            (np.ndarray.take, (step, halves, 0, self._local)),  # each half's scale on its rows
            (np.multiply, (step[2 * f : 4 * f], self._local, self._local)),
            (np.add, (self._local, step[: 2 * f], self._local)),
            (np.ndarray.dot, (self._local, self._consensus_t, self._weights)),
        ]
        self.terms: GraphTerms | None = None  # the graph in use

    def use(self, terms: GraphTerms) -> None:
        """The graph from now on: its laplacian (`laplacian_t` = M', so `errors = y . laplacian_t` for stacked
        states y (4, N)), gossip and mixing weights and cost."""
        if terms is self.terms:
            return
        self.terms = terms
        for held, matrix in ((self.laplacian_t, terms.laplacian), (self._consensus_t, terms.consensus),
                             (self._coupling_t, terms.coupling), (self._effort_t, terms.effort_weights)):
            held[...] = matrix.T
        self._w_ii[0], self._q[0] = np.diag(terms.consensus), terms.error_weights[0]

    def at(self, gains: StepGains) -> None:
        """The episode's step sizes: the step's table is affine in them."""
        fixed, pull, critic, actor = self._step_tables.combine
        self._step_combine[...] = fixed + gains.actor * gains.pull * pull + gains.critic * critic + gains.actor * actor

    @property
    def weights(self) -> Array:
        """(N, 2F) every agent's `[W_c | W_a]`."""
        return self._weights.T.copy()

    @weights.setter
    def weights(self, weights: Array) -> None:
        self._weights[...] = np.asarray(weights).T

    @property
    def local(self) -> Array:
        """(N, 2F) the weights of the last `learn()` before its gossip."""
        return self._local.T.copy()

    def act(self) -> None:
        """`actions` = every actor on its own error in `errors` (eq. 9)."""
        for call, args in self._act:
            call(*args)

    def learn(self) -> None:
        """The local step of every agent from `errors`, `rates` and `actions`, then the gossip: new weights."""
        for call, args in self._learn:
            call(*args)

    def policy(self, e: Array) -> Array:
        """(N, 2) every actor on its own error `e` (N, 4)."""
        self.errors[...] = e.T
        self.act()
        return self.actions.T.copy()

    def update(self, e: Array, u: Array, p_rate: Array) -> None:
        """`learn()` on one tick's (N, 4) errors, (N, 2) policy actions and (N, 2) error rates."""
        self.errors[...], self.actions[...], self.rates[...] = e.T, u.T, p_rate.T
        self.learn()


_Call = tuple[Callable[..., Any], tuple[Any, ...]]


def _products_calls(products: _Products, block: Array, out: Array, combine: Array | None = None) -> list[_Call]:
    """The three calls of `products` on the rows `block` into `out` (`combine`: the table, if not its first)."""
    p = products.pairs
    pairs, half = np.zeros((2 * p, block.shape[1])), np.zeros((p, block.shape[1]))
    return [(np.ndarray.take, (block, products.rows, 0, pairs)), (np.multiply, (pairs[:p], pairs[p:], half)),
            (np.ndarray.dot, (products.combine[0] if combine is None else combine, half, out))]


def _d_entry(forms: Array, a: int, b: int) -> Array:
    """(4, 4) the quadratic form of `D_ab = grad_phi_a,p . grad_phi_b,p = 4 (Q_a e)_p . (Q_b e)_p`."""
    return 4.0 * forms[a, 2:, :].T @ forms[b, 2:, :]


def _policy_products(forms: Array, layout: _Layout, r_self: float) -> _Products:
    """u_m = -1/R_ii sum_f W_a,f (Q_f e)_m+2 over the block e .. actor."""
    base = layout.start["e"]
    width = layout.span("e", "actor").stop - base
    c = np.zeros((2, width, width))
    actor = layout.start["actor"] - base
    for f, form in enumerate(forms):
        c[:, actor + f, :4] = -form[2:, :] / r_self
    return _products(c)


def _regressor_products(forms: Array, layout: _Layout, d_pairs: list[tuple[int, int]]) -> _Products:
    """[sigma | |e|^2 | |u|^2 | D entries] over the block [e | rate | u]: sigma_f = 2 (Q_f e) . [e_p; rate]."""
    f = len(forms)
    c = np.zeros((f + 2 + len(d_pairs), 8, 8))
    for i, form in enumerate(forms):
        c[i, :4, 2:6] = 2.0 * form.T  # e_k edot_m, edot = [e_p, rate] in rows 2..5
    c[f, range(4), range(4)] = 1.0
    c[f + 1, [6, 7], [6, 7]] = 1.0
    for i, (a, b) in enumerate(d_pairs):
        c[f + 2 + i, :4, :4] = _d_entry(forms, a, b)
    return _products(c)


def _step_products(layout: _Layout, d_pairs: list[tuple[int, int]], f: int) -> _Products:
    """[pulled W | w_ii sigma | D_mix W_a | delta' | sw' | n | n] over the block sigma .. q, as four tensors: the
    fixed part and the parts of the actor's pull (g_a F2), the critic's gain g_c and the actor's g_a."""
    base = layout.start["sigma"]
    width = layout.span("sigma", "q").stop - base

    def at(name: str, i: int = 0) -> int:
        return layout.start[name] - base + i

    fixed, pull, critic, actor = (np.zeros((4 * f + 4, width, width)) for _ in range(4))
    one, delta, sw, n = at("one"), 4 * f, 4 * f + 1, [4 * f + 2, 4 * f + 3]
    for i in range(f):
        fixed[i, one, at("critic", i)] = fixed[f + i, one, at("actor", i)] = 1.0  # W
        pull[f + i, one, at("critic", i)], pull[f + i, one, at("actor", i)] = 1.0, -1.0  # += g (W_c - W_a)
        fixed[2 * f + i, at("sigma", i), at("w_ii")] = 1.0
        critic[delta, at("sigma", i), at("critic", i)] = -1.0
        actor[sw, at("sigma", i), at("critic", i)] = 0.25
        fixed[n, at("sigma", i), at("sigma", i)] = 1.0
    for i, (a, b) in enumerate(d_pairs):  # D_mix W_a: row a gets D_ab W_a,b and row b D_ab W_a,a
        fixed[3 * f + a, at("d_mixed", i), at("actor", b)] += 1.0
        if a != b:
            fixed[3 * f + b, at("d_mixed", i), at("actor", a)] += 1.0
    critic[delta, at("ee"), at("q")] = critic[delta, at("effort"), one] = -1.0
    fixed[n, one, one] = 1.0
    return _products(fixed, pull, critic, actor)
