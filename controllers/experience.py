"""The paper's learning on robots: each agent's actor-critic steps on the tick's measured errors, then gossip.

The update is `controllers.learning`'s, the code `train` runs on the error model: here the errors `e_i`
and the graph are what the robots measured (their filtered states through the deployed controller's
controlled points), the applied action is the actor's plus the training config's bounded excitation, and
the critic's regressor is built from the policy actions as the recipe says (erratum 3).

Weights are checked after every step (finite) and at every episode's end (the actor still stabilises the
error system, as `train` checks its initial policy): a failed check stops the learning and the last good
weights stand.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.actor_critic import equivalent_gains, gain_matrix, make_basis
from controllers.evaluation import scenario_comparison, stabilises
from controllers.graph import Array, range_adjacency
from controllers.learning import ConsensusStep, GraphCache, StepGains, policy_actions
from controllers.scenarios import get_scenario
from controllers.training import TrainingConfig


class LearningStopped(Exception):
    """The weights failed a check: learning stops, the last good weights stand."""


@dataclass
class EpisodeRecord:
    """One episode of learning as the records keep it."""

    episode: int  # from 1
    steps: int
    ended: str  # the stop reason: "completed" at its last step, else why it ended early
    cost: float  # sum over ticks and agents of r_i dt, under the applied actions
    cost_over_lqr: float  # the mean actor's cost over the centralised LQR on the benchmark
    k_q: float
    k_p: float
    disagreement: float  # max_ij |W_i - W_j| of [critic | actor] after the episode's last gossip
    learned: int = 0  # ticks learned from (those the clamp did not cut)
    actor_sum: list[float] = field(default_factory=list)  # per agent
    critic_sum: list[float] = field(default_factory=list)
    weights: list[list[float]] = field(default_factory=list)  # per agent [critic | actor]
    excitation: float = 1.0  # the episode's excitation, a fraction of the config's amplitude (the schedule's)
    spacing_rms: float = math.nan  # m, RMS separation error over the episode (true where a simulator says it)
    ended_kind: str = ""  # how it ended, as the run core's kind of stop names it ("": a record of before kinds were kept)

    def row(self) -> dict[str, Any]:
        """A flat row for the CSV (weights per agent and feature)."""
        out: dict[str, Any] = {k: getattr(self, k) for k in ("episode", "steps", "ended", "cost", "cost_over_lqr",
                                                           "k_q", "k_p", "disagreement", "learned", "excitation",
                                                           "spacing_rms", "ended_kind")}
        for i, w in enumerate(self.weights):
            half = len(w) // 2
            out.update({f"a{i}.critic{j}": c for j, c in enumerate(w[:half])})
            out.update({f"a{i}.actor{j}": a for j, a in enumerate(w[half:])})
        return out


@dataclass(frozen=True)
class Heard:
    """What a neighbour's agent said of one tick: its local error, its actor's action, its weights then."""

    error: Array
    action: Array
    weights: Array | None
    tick: int
    clamped: bool = False  # the clamp cut its command of that tick
    updated: int = 0  # its weights are after the team's update of this tick (0: of none yet)
    pose: tuple[float, float, float] | None = None  # its robot's (x, y, theta) as it sensed that tick
    a0: Array | None = None  # the reference acceleration at its robot's time of that tick (its row of the update's)


@dataclass(frozen=True)
class _Said:
    """What this agent said of one tick, and the graph and reference acceleration it saw then."""

    tick: int
    error: Array
    action: Array
    a0: Array
    adjacency: Array
    pose: tuple[float, float, float] | None = None


class ConsensusLearner:
    """The learning agents of a team, one row each: their weights, their excitation, their update."""

    def __init__(self, training: TrainingConfig, weights: Array | None = None, *,
                 look_ahead: float | None = None) -> None:
        """`look_ahead` (m, the controlled point's lever): one laptop's agent forms each tick's team update on the
        range graph of the poses every agent said of it (the same for every agent), not on its own view of it."""
        self.training, self.look_ahead = training, look_ahead
        self.scenario = get_scenario(training.scenario)
        self.basis = make_basis(training.basis)
        n = self.scenario.size
        initial = np.tile(self.basis.lift(np.array(training.initial_weights)), (n, 2))
        self.weights = np.array(initial if weights is None else weights, dtype=float)
        if self.weights.shape != initial.shape:
            raise ValueError(f"weights of shape {self.weights.shape}, expected {initial.shape} for {training.scenario}")
        self.good = self.weights.copy()  # the last weights that passed every check
        self._comparisons: dict[str, Any] = {}
        self._graph = GraphCache(training.weighting, training.cost)
        self._phases = np.zeros((n, 2, len(training.excitation_frequencies)))
        self._step = ConsensusStep(self.basis, n, training.r_self)  # the update `train` runs, on what was measured
        self._step.at(StepGains.at_episode(0, training.dt))
        self.skewed = 0  # one laptop's agent: updates that took a neighbour's message of a later tick (one missed)
        self.excitation_scale = 1.0  # this episode's fraction of the config's excitation amplitude
        self._clear_episode()

    def _clear_episode(self) -> None:
        """What one episode keeps: one laptop's agent's ticks said and heard but not yet updated on, its weights
        after its last updates and how far each neighbour's were after the same one; the ticks learned from."""
        self._said: dict[int, _Said] = {}
        self._heard: dict[int, dict[int, Heard]] = {}
        self._after: dict[int, Array] = {}
        self._agreement: dict[int, float] = {}
        self._clamped: dict[int, bool] = {}  # our ticks whose command is out: whether the clamp cut it
        self._done = 0  # the last tick the team's update has been formed of
        self.updates = 0  # ticks learned from, this episode

    @property
    def updated_through(self) -> int:
        """One laptop's agent: the last tick the team's update has been formed of (its weights are after it)."""
        return self._done

    @property
    def size(self) -> int:
        return self.basis.size

    def begin(self, episode: int, seed: int, excitation: float = 1.0) -> None:
        """Episode `episode` (from 0): its step sizes, its excitation phases drawn from `(seed, episode)` and its
        excitation's fraction of the config's amplitude (a schedule's: `excitation_scale`)."""
        t = self.training
        self.excitation_scale = excitation
        self._step.at(StepGains.at_episode(episode, t.dt, t.critic_rate, t.actor_rate, t.actor_pull, t.rate_decay))
        rng = np.random.default_rng([seed, episode])
        self._phases = rng.uniform(0.0, 2 * np.pi, self._phases.shape)
        self._clear_episode()

    def excitation(self, t: float) -> Array:
        """(N, 2) the bounded probing noise at run time `t`: amplitude times a sum of sines per axis."""
        return self.excitation_scale * self.training.excitation(t, self._phases)

    def policy(self, errors: Array) -> Array:
        """(N, 2) each agent's actor on its own error (eq. 9)."""
        return policy_actions(self.basis, self.weights, errors, self.training.r_self)

    def act(self, errors: Array, t: float) -> tuple[Array, Array]:
        """(N, 2) every agent's actor on its own error (eq. 9) plus the excitation at run time `t`, and the
        actors' alone."""
        u = self.policy(errors)
        return u + self.excitation(t), u

    def update(self, errors: Array, adjacency: Array, pinning: Array, a0: Array, u: Array) -> None:
        """Every agent's local step on one tick's errors, graph and policy actions `u` (the model's regressor is
        built from these, erratum 3), then the gossip. `a0` (N, 2): the reference acceleration at each agent's
        time. A tick whose commands the clamp cut is not learned from (`learn` skips it): the robots then do
        not move as the error model the critic's regressor assumes."""
        terms = self._graph(adjacency, pinning)
        p_rate = terms.laplacian.dot(u) - terms.pinning[:, None] * a0
        step = self._step
        step.use(terms)
        step.weights = self.weights
        with np.errstate(over="ignore", invalid="ignore"):  # weights blowing up are checked for just below
            step.update(errors, u, p_rate)
        new = step.weights
        if not np.all(np.isfinite(new)):
            self.weights = self.good.copy()
            raise LearningStopped("the weights went non-finite; the last good weights stand")
        self.weights = new
        self.updates += 1

    def step_agent(self, own: int, errors: Array, adjacency: Array, pinning: Array, a0: Array, t: float,
                   heard: Mapping[int, Sequence[Heard]], tick: int,
                   pose: tuple[float, float, float] | None = None) -> tuple[Array, Array]:
        """One tick of agent `own` alone (one laptop's learner). The team's update of a tick is formed from what
        every agent said of it (its e_j, u_j: the paper's exchange; `heard[j]` are a neighbour's last messages,
        ours are kept), tick by tick in order as the messages come in, so that every agent forms the same
        update from the same data and they hold the same weights; then our actor acts on our error now.
        Returns the action to apply (the actor's plus the excitation) and the actor's alone (what our
        message says, with our error and our weights)."""
        self._form(own, heard, pinning)
        action = self.policy(errors)[own]
        self._said[tick] = _Said(tick, errors[own].copy(), action, a0.copy(), np.array(adjacency, dtype=float), pose)
        for j, said in heard.items():
            for h in said:  # its weights after a tick's update, against ours after the same (the agents need not
                if h.weights is not None and h.updated in self._after:  # be as far: either may wait for a message)
                    self._agreement[j] = float(np.linalg.norm(self._after[h.updated] - h.weights))
        return action + self.excitation(t)[own], action

    def finish_episode(self, own: int, heard: Mapping[int, Sequence[Heard]], pinning: Array) -> None:
        """One laptop's agent at its episode's end: the team's updates of the last ticks every agent said, from
        the neighbours' last messages (up to their episodes' ends), as each of them forms them. Whichever agent
        ended first, all then hold the same weights."""
        self._form(own, heard, pinning)

    def _form(self, own: int, heard: Mapping[int, Sequence[Heard]], pinning: Array) -> None:
        """The team's update of each of our ticks, in order, whose every agent's message has come."""
        for j, said in heard.items():
            kept = self._heard.setdefault(j, {})
            kept.update({h.tick: h for h in said if h.tick > self._done})
        while self._said and min(self._said) in self._clamped:  # our tick is done (its command is out)
            first = min(self._said)
            theirs = {j: self._of_tick(j, first) for j in self._heard}
            if any(h is None for h in theirs.values()):
                break  # a neighbour has not said it yet
            self._update(own, self._said.pop(first), self._clamped.pop(first), theirs, pinning)  # type: ignore[arg-type]
            self._done = first
            for kept in self._heard.values():  # what came before the tick done is not needed again
                for old in [k for k in kept if k <= first]:
                    del kept[old]

    def _of_tick(self, j: int, tick: int) -> Heard | None:
        """Neighbour j's message of `tick`; one of a later tick if that one was missed (superseded in transit)."""
        said = self._heard[j]
        if tick in said:
            return said.pop(tick)
        later = [k for k in said if k > tick]
        if not later:
            return None
        self.skewed += 1
        return said[min(later)]

    def discard(self, tick: int) -> None:
        """Our `tick` sent no command (a stop): no agent forms its update, ours neither."""
        self._said.pop(tick, None)

    def commanded(self, tick: int, clamped: bool) -> None:
        """Our command of `tick` is out; whether the clamp cut it (then no agent learns from that tick)."""
        self._clamped[tick] = clamped

    def _update(self, own: int, mine: _Said, clamped: bool, theirs: Mapping[int, Heard], pinning: Array) -> None:
        if not (clamped or any(h.clamped for h in theirs.values())):
            e, u = np.zeros((len(self.weights), 4)), np.zeros((len(self.weights), 2))
            e[own], u[own] = mine.error, mine.action
            for j, h in theirs.items():
                e[j], u[j] = h.error, h.action
            a0 = mine.a0.copy()  # each agent's row as it said it: the same for every agent
            for j, h in theirs.items():
                if h.a0 is not None:
                    a0[j] = h.a0
            self.update(e, self._agreed_graph(own, mine, theirs), pinning, a0, u)
        self._after = {k: w for k, w in self._after.items() if k > mine.tick - 5}
        self._after[mine.tick] = self.weights[own].copy()

    def _agreed_graph(self, own: int, mine: _Said, theirs: Mapping[int, Heard]) -> Array:
        """The range graph of a tick every agent forms alike: of the controlled points of the poses each agent said
        (each agent's own view of the others differs a little, and near the range it can differ by an edge);
        this agent's own view where a pose is missing (an older agent's messages)."""
        said = {own: mine.pose, **{j: h.pose for j, h in theirs.items()}}
        poses = [said.get(i) for i in range(len(self.weights))]
        if self.look_ahead is None or any(p is None for p in poses):
            return mine.adjacency
        lever = self.look_ahead
        points = np.array([[p[0] + lever * math.cos(p[2]), p[1] + lever * math.sin(p[2])] for p in poses if p])
        return range_adjacency(points, self.scenario.formation.comm_range)

    def end_episode(self) -> None:
        """Check the actor still stabilises the error system; keep the weights as the last good ones if so."""
        gain = self.gain
        if not stabilises(self.scenario, gain, self.training.dt):
            k_q, k_p = equivalent_gains(gain)
            self.weights = self.good.copy()
            raise LearningStopped(f"the actor no longer stabilises the error system (k_q={k_q:.4g}, k_p={k_p:.4g}); "
                                  "the last good weights stand")
        self.good = self.weights.copy()

    @property
    def gain(self) -> Array:
        """The 2x4 gain of the agents' mean actor."""
        return gain_matrix(self.basis, self.weights[:, self.size:].mean(0), self.training.r_self)

    def cost_over_lqr(self, graph: str = "formation") -> float:
        """The mean actor's cost over the centralised LQR on the scenario's frozen `graph` (as `train` reports)."""
        if graph not in self._comparisons:
            self._comparisons[graph] = scenario_comparison(self.scenario, graph, **self.training.benchmark_weights)  # type: ignore[arg-type]
        return float(self._comparisons[graph].ratio(self.gain))

    def disagreement(self) -> float:
        """max_ij ||W_i - W_j|| over the agents' [critic | actor] rows after the same gossip (one laptop's
        agent: its own against each neighbour's after the same tick's update, as they said)."""
        if self._agreement:
            return max(self._agreement.values())
        w = self.weights
        return max((float(np.linalg.norm(w[i] - w[j])) for i in range(len(w)) for j in range(i + 1, len(w))), default=0.0)

    def record(self, episode: int, steps: int, ended: str, cost: float, spacing_rms: float = math.nan,
               ended_kind: str = "") -> EpisodeRecord:
        k_q, k_p = equivalent_gains(self.gain)
        f = self.size
        return EpisodeRecord(episode, steps, ended, cost, self.cost_over_lqr(), k_q, k_p, self.disagreement(),
                             learned=self.updates, actor_sum=self.weights[:, f:].sum(1).tolist(),
                             critic_sum=self.weights[:, :f].sum(1).tolist(), weights=self.weights.tolist(),
                             excitation=self.excitation_scale, spacing_rms=spacing_rms, ended_kind=ended_kind)


def excitation_scale(means: Sequence[Array], settle: float, floor: float) -> float:
    """The next episode's fraction of the excitation amplitude, shrinking as the weights settle: the mean actor's
    relative change over the last episode over `settle` (a change of `settle` or more explores in full), held
    within [floor, 1]. Exploring costs spacing: once the actor has learned, less of it is needed."""
    if len(means) < 2:
        return 1.0
    last, before = np.asarray(means[-1]), np.asarray(means[-2])
    change = float(np.linalg.norm(last - before) / max(float(np.linalg.norm(before)), 1e-12))
    return float(min(1.0, max(floor, change / settle)))
