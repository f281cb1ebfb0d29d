"""Training of the consensus actor-critic on a scenario: episodes of local learning, each step followed by gossip.

Vectorised over agents (one numpy expression per quantity per step), deterministic for a seed.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import numpy as np

from controllers.actor_critic import BASES, INITIAL_WEIGHTS, equivalent_gains, gain_matrix, make_basis
from controllers.errors import TrainingConfigError, UnknownNameError
from controllers.evaluation import scenario_comparison, stabilises
from controllers.graph import WEIGHTINGS, Array, disagreement
from controllers.learning import PAPER_COST, ConsensusStep, CostWeights, GraphTerms, StepGains
from controllers.scenarios import SCENARIOS, SHAPES, get_scenario, sample_initial_states


@dataclass(frozen=True)
class TrainingConfig:
    """Everything that determines a training run; with the seed, it reproduces the weights bit for bit."""

    scenario: str = "two_robot_1m"
    seed: int = 0
    episodes: int = 200
    steps: int | None = None  # per episode; None: the scenario's
    dt: float = 0.1
    basis: str = "isotropic3"
    weighting: str = "max_degree"
    initial_weights: tuple[float, float, float] = INITIAL_WEIGHTS
    critic_rate: float = 2.0
    actor_rate: float = 0.5
    actor_pull: float = 1.0
    rate_decay: float = 0.05
    excitation_amplitude: float = 0.05
    excitation_frequencies: tuple[float, ...] = (0.3, 0.7, 1.3, 2.9)
    q_weight: float = 1.0  # the cost the agents learn on (r_i, eq. 5) ...
    r_self: float = 1.0
    r_neighbour: float = 0.3
    benchmark: CostWeights = PAPER_COST  # ... and the one their ratios to LQR are measured in
    start_spread: float = 0.5
    start_speed: float = 0.4
    start_heading: float = math.pi / 4
    collision_distance: float = 0.5
    stop_tolerance: float = 0.0  # 0: always run `episodes`
    stop_window: int = 10

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainingConfig:
        """A config from plain data (a YAML or JSON mapping); unknown keys are refused here, values by `validate`."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise TrainingConfigError(unknown[0], data[unknown[0]], "known keys only: " + ", ".join(sorted(known)))
        defaults = cls()
        values = {k: _plain(v, getattr(defaults, k)) for k, v in data.items()}
        if "benchmark" in values:
            values["benchmark"] = _cost_weights(values["benchmark"])
        return cls(**values)

    @property
    def episode_steps(self) -> int:
        return self.steps if self.steps is not None else get_scenario(self.scenario).steps

    @property
    def cost(self) -> CostWeights:
        """The cost the agents learn on."""
        return CostWeights(self.q_weight, self.r_self, self.r_neighbour)

    @property
    def benchmark_weights(self) -> dict[str, float]:
        """The benchmark cost as keyword arguments of the evaluation functions."""
        return asdict(self.benchmark)

    def excitation(self, t: Array | float, phases: Array) -> Array:
        """The bounded probing noise at run times `t` (any shape), per agent and axis: the amplitude times a sum of
        sines at the excitation frequencies, each agent's and axis' `phases` (N, 2, F) its own; (*t.shape, N, 2).
        One formula for the model's training and the robots' learning."""
        freqs = np.asarray(self.excitation_frequencies)
        return self.excitation_amplitude * np.sin(np.asarray(t)[..., None, None, None] * freqs + phases).sum(-1)

    def validate(self) -> None:
        """Refuse, in one line, a config that cannot train; checks the initial policy's stability last."""
        _scenario(self.scenario)
        _choice("basis", self.basis, BASES)
        _choice("weighting", self.weighting, WEIGHTINGS)
        _integer("seed", self.seed, 0)
        _integer("episodes", self.episodes, 1)
        _integer("stop_window", self.stop_window, 1)
        if self.steps is not None:
            _integer("steps", self.steps, 1)
        for name in ("dt", "critic_rate", "actor_rate", "actor_pull", "q_weight", "r_self"):
            _number(name, getattr(self, name), positive=True)
        for name in ("rate_decay", "excitation_amplitude", "r_neighbour", "start_spread", "start_speed",
                     "start_heading", "collision_distance", "stop_tolerance"):
            _number(name, getattr(self, name), positive=False)
        for name in ("q_weight", "r_self", "r_neighbour"):
            _number(f"benchmark.{name}", getattr(self.benchmark, name), positive=name != "r_neighbour")
        freqs = self.excitation_frequencies
        if not isinstance(freqs, tuple) or not freqs or not all(_finite(w) and w > 0 for w in freqs):
            raise TrainingConfigError("excitation_frequencies", _listed(freqs), "a non-empty list of positive numbers")
        if not isinstance(self.initial_weights, tuple) or len(self.initial_weights) != 3 or not all(
            _finite(w) for w in self.initial_weights
        ):
            raise TrainingConfigError("initial_weights", _listed(self.initial_weights), "a list of 3 numbers")
        gain = gain_matrix(make_basis(self.basis), make_basis(self.basis).lift(np.array(self.initial_weights)), self.r_self)
        if not stabilises(get_scenario(self.scenario), gain, self.dt):
            k_q, k_p = equivalent_gains(gain)
            raise TrainingConfigError(
                "initial_weights", list(self.initial_weights),
                f"weights whose policy stabilises the closed loop of {self.scenario} at dt={self.dt:g} "
                f"(these give k_q={k_q:g}, k_p={k_p:g}, which do not)",
            )


def _plain(value: Any, default: Any) -> Any:
    """Lists as tuples, and whole numbers as floats in float fields (YAML's `1` is 1.0 there): equal configs compare
    and serialise alike."""
    if isinstance(value, list):
        return tuple(_plain(v, 0.0) for v in value)
    whole = isinstance(value, int) and not isinstance(value, bool)
    return float(value) if whole and isinstance(default, (float, tuple)) else value


def _cost_weights(value: Any) -> CostWeights:
    if isinstance(value, CostWeights):
        return value
    known = {f.name for f in fields(CostWeights)}
    if not isinstance(value, dict):
        raise TrainingConfigError("benchmark", value, "a mapping of " + ", ".join(sorted(known)))
    unknown = sorted(set(value) - known)
    if unknown:
        raise TrainingConfigError(f"benchmark.{unknown[0]}", value[unknown[0]], "known keys only: " + ", ".join(sorted(known)))
    return CostWeights(**{k: _plain(v, 0.0) for k, v in value.items()})


def _listed(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _scenario(value: Any) -> None:
    """A registered scenario's name or a shape's (`wedge_8`, `controllers.scenarios.shape_scenario`)."""
    try:
        if isinstance(value, str) and get_scenario(value):
            return
    except UnknownNameError:
        pass
    raise TrainingConfigError("scenario", value, "one of " + ", ".join(sorted(SCENARIOS)) + ", or a shape's "
                              "<shape>_<N>[_s<spacing>][_r<range>] (shape: " + ", ".join(SHAPES) + ")")


def _choice(key: str, value: Any, options: dict[str, Any]) -> None:
    if not isinstance(value, str) or value not in options:
        raise TrainingConfigError(key, value, "one of " + ", ".join(sorted(options)))


def _integer(key: str, value: Any, lo: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < lo:
        raise TrainingConfigError(key, value, f"an integer >= {lo}")


def _number(key: str, value: Any, positive: bool) -> None:
    if not _finite(value) or value < 0 or (positive and value == 0):
        raise TrainingConfigError(key, value, "a number > 0" if positive else "a number >= 0")


@dataclass(frozen=True)
class TrainingHistory:
    """Per-episode records (index = episode)."""

    actor_sum: Array  # (E, N) sum of each agent's actor weights at the episode's end
    critic_sum: Array  # (E, N)
    actor_disagreement: Array  # (E,) max_ij |W_a,i - W_a,j| at the episode's end
    critic_disagreement: Array  # (E,)
    collisions: Array  # (E,) bool: ended early, two robots closer than the collision distance
    steps: Array  # (E,) steps run
    cost_ratio: Array  # (E,) mean actor's continuous cost ratio to LQR on the formation graph (nan if untracked)

    def to_dict(self) -> dict[str, list[Any]]:
        return {k: np.asarray(v).tolist() for k, v in asdict(self).items()}


@dataclass(frozen=True)
class TrainingResult:
    config: TrainingConfig
    critic: Array  # (N, F) final critic weights per agent
    actor: Array  # (N, F) final actor weights per agent
    history: TrainingHistory
    positions: Array  # (Z, N, 2) the last episode's robot positions
    reference: Array  # (Z, 2) the last episode's reference positions

    @property
    def gain(self) -> Array:
        """The 2x4 gain of the agents' average actor (they agree to rounding at the end)."""
        return gain_matrix(make_basis(self.config.basis), self.actor.mean(axis=0), self.config.r_self)

    @property
    def gains(self) -> tuple[float, float]:
        """`(k_q, k_p)` of the equivalent `u = -k_q e_q - k_p e_p`."""
        return equivalent_gains(self.gain)


ProgressCallback = Callable[[int, "EpisodeSummary"], None]


@dataclass(frozen=True)
class EpisodeSummary:
    episode: int
    episodes: int
    cost_ratio: float
    disagreement: float
    collision: bool


@dataclass(frozen=True)
class _ModelGraph:
    """The graph of one step on the model: its learning terms and what the model adds (recomputed when it changes)."""

    key: bytes  # the pairwise distance bands it was built from
    collision: bool
    terms: GraphTerms
    pinned_acceleration: list[Array]  # per step (2, N): b_i a0(t_k), the reference's push on each local error rate


def _model_graph(bands: Array, limits: tuple[int, int], pairs: Array, pinning0: Array, config: TrainingConfig,
                 ref_a: Array) -> _ModelGraph:
    """The graph of the pairs' distance `bands`; a pair is in range (colliding) if its band is at most `limits[0]` (`[1]`)."""
    adjacency = np.zeros((pinning0.size, pinning0.size))
    linked = pairs[bands <= limits[0]]
    adjacency[linked[:, 0], linked[:, 1]] = adjacency[linked[:, 1], linked[:, 0]] = 1.0
    terms = GraphTerms.of(adjacency, pinning0, config.weighting, config.cost)
    return _ModelGraph(bands.tobytes(), bool((bands <= limits[1]).any()), terms,
                       list(terms.pinning[None, None, :] * ref_a[:, :, None]))


def train(config: TrainingConfig, progress: ProgressCallback | None = None, track_cost: bool = True) -> TrainingResult:
    """Run the consensus actor-critic training on `config.scenario`; `progress(episode, summary)` after each episode.

    Per step: graph, local errors, policy actions and their error rates, one `ConsensusStep` (the step a
    learner on robots takes), then the robots move under the excited actions.
    """
    config.validate()
    scenario = get_scenario(config.scenario)
    basis = make_basis(config.basis)
    rng = np.random.default_rng(config.seed)
    n, dt, z, f = scenario.size, config.dt, config.episode_steps, basis.size
    offsets, pinning0 = scenario.formation.offset_array, scenario.formation.pinning_array
    range2, collision2 = scenario.formation.comm_range**2, config.collision_distance**2
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)], dtype=int).reshape(-1, 2)
    pair_diff_t = np.zeros((n, len(pairs)))  # (N, P): column = y_i - y_j of one pair
    pair_diff_t[pairs[:, 0], np.arange(len(pairs))], pair_diff_t[pairs[:, 1], np.arange(len(pairs))] = 1.0, -1.0
    # One sorted search per step gives both the graph and the collisions: each pair's band (below both squared
    # distances, between them, beyond both); the bands' bytes change only if the graph or a collision does.
    bounds = np.sort([range2, collision2])
    limits = (int(range2 > collision2), int(collision2 > range2))  # the last band in range, the last colliding
    # The step's lead rows are the model's state, agents as columns: y = [q - offset - q0, p - p0] (so
    # e = y M'), then the positions q - q0 (their differences are the pairs' gaps).
    step = ConsensusStep(basis, n, config.r_self, lead=6)
    step.weights = np.tile(basis.lift(np.array(config.initial_weights)), (n, 2))  # [critic | actor] per agent
    lead, errors, rates, actions, laplacian_t = step.lead, step.errors, step.rates, step.actions, step.laplacian_t
    y, positions = lead[:4], lead[4:]
    moving, moved = step.moving, np.zeros_like(lead)
    comparison = (scenario_comparison(scenario, "formation", **config.benchmark_weights)  # type: ignore[arg-type]  # CostWeights' keys
                  if track_cost else None)
    times = dt * np.arange(z + 1)
    ref_q, ref_p, ref_a = scenario.reference().at(times)
    ref_x = np.concatenate([ref_q, ref_p], axis=1)
    freqs = np.asarray(config.excitation_frequencies)
    # The exact zero-order hold of the double integrator: y+ = Phi y + Gamma u + (Phi x0 - x0+), the last term
    # fixed per episode; one product over the rows [y | q - q0 | e | rate | u] moves both state blocks.
    phi = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    gamma = np.vstack([0.5 * dt * dt * np.eye(2), dt * np.eye(2)])
    move = np.zeros((6, moving.shape[0]))
    move[:4, :4], move[:4, -2:] = phi, gamma
    move[4:] = move[:2]
    drift = ref_x[:-1] @ phi.T - ref_x[1:]
    at_offsets = np.zeros((6, n))
    at_offsets[4:] = offsets.T

    records: dict[str, list[Any]] = {fl.name: [] for fl in fields(TrainingHistory)}
    means: list[Array] = []
    graph: _ModelGraph | None = None
    for episode in range(config.episodes):
        q, p = sample_initial_states(rng, scenario, config.start_spread, config.start_speed, config.start_heading)
        phases = rng.uniform(0.0, 2 * np.pi, (n, 2, freqs.size))
        noise = config.excitation(times[:-1], phases)
        forced = (noise @ gamma.T + drift[:, None, :]).transpose(0, 2, 1)  # (Z, 4, N)
        forcing = list(np.concatenate([forced, forced[:, :2]], axis=1) + at_offsets)
        step.at(StepGains.at_episode(episode, dt, config.critic_rate, config.actor_rate, config.actor_pull,
                                     config.rate_decay))
        y[...] = (np.concatenate([q - offsets, p], axis=1) - ref_x[0]).T
        positions[...] = y[:2] + offsets.T
        trace: list[Array] = []
        collided, steps_run = False, z
        for k in range(z + 1):
            trace.append(positions.copy())
            gaps = positions.dot(pair_diff_t)
            bands = bounds.searchsorted(_ONES2.dot(gaps * gaps), "right")
            if graph is None or bands.tobytes() != graph.key:
                graph = _model_graph(bands, limits, pairs, pinning0, config, ref_a)
                step.use(graph.terms)
                pinned = graph.pinned_acceleration
            if graph.collision and k:
                collided, steps_run = True, k
                break
            if k == z:
                break
            y.dot(laplacian_t, errors)
            step.act()
            actions.dot(laplacian_t, rates)
            np.subtract(rates, pinned[k], out=rates)
            step.learn()
            move.dot(moving, moved)
            np.add(moved, forcing[k], out=lead)
        weights = step.weights
        critic, actor = weights[:, :f], weights[:, f:]
        ratio = comparison.ratio(gain_matrix(basis, actor.mean(0), config.r_self)) if comparison else float("nan")
        spread = disagreement(actor)
        for key, value in (
            ("actor_sum", actor.sum(1)), ("critic_sum", critic.sum(1)), ("actor_disagreement", spread),
            ("critic_disagreement", disagreement(critic)), ("collisions", collided), ("steps", steps_run),
            ("cost_ratio", ratio),
        ):
            records[key].append(value)
        if progress is not None:
            progress(episode, EpisodeSummary(episode, config.episodes, ratio, spread, collided))
        means.append(actor.mean(0))
        if settled(means, config.stop_window, config.stop_tolerance):
            break
    history = TrainingHistory(**{k: np.asarray(v) for k, v in records.items()})
    path = np.full((z, n, 2), np.nan)  # the last episode's, nan after an early end
    path[: min(len(trace), z)] = np.transpose(trace[:z], (0, 2, 1))
    return TrainingResult(config, critic.copy(), actor.copy(), history, path + ref_q[:z, None, :], ref_q[:z])


_ONES2 = np.ones(2)


RATES = ("critic_rate", "actor_rate", "actor_pull")  # the update's step sizes, the recipe's by default
MODEL_EPISODES = 3  # episodes `check_rates` trains on the model


def diverges_on_model(config: TrainingConfig, episodes: int = MODEL_EPISODES) -> str | None:
    """Why the update would throw its weights away within the config's first `episodes` on its scenario's error
    model (the update, rates, excitation and cost the robots learn with), or None. The first episodes take the
    largest steps (s_k decays): on both shipped scenarios every rate that diverged within 200 episodes did so in
    the first (the actor's at `actor_rate actor_pull dt` > 2, the pull's overshoot; the critic's LMS from 30-50 on
    four robots, 50-100 on two)."""
    trial = replace(config, episodes=min(episodes, config.episodes), stop_tolerance=0.0)
    with np.errstate(all="ignore"):  # weights blowing up are what is looked for
        result = train(trial, track_cost=False)
    history = result.history
    finite = np.isfinite(history.actor_sum).all(1) & np.isfinite(history.critic_sum).all(1)
    if not finite.all():
        return f"the weights went non-finite in episode {int(np.argmin(finite)) + 1}"
    if not stabilises(get_scenario(config.scenario), result.gain, config.dt):
        k_q, k_p = result.gains
        return (f"after {len(history.steps)} episodes the actor no longer stabilises the error system "
                f"(k_q={k_q:.3g}, k_p={k_p:.3g})")
    return None


def check_rates(config: TrainingConfig) -> None:
    """Refuse, in one line naming the rate to blame, rates the update diverges with on the model: it would on the
    robots too, after their time was spent. The rate blamed is the one that, the other rates the recipe's,
    diverges alone (the first changed one if only together)."""
    why = diverges_on_model(config)
    if why is None:
        return
    recipe = TrainingConfig()
    changed = [k for k in RATES if getattr(config, k) != getattr(recipe, k)] or list(RATES)

    def alone(key: str) -> bool:
        others = {k: getattr(recipe, k) for k in RATES if k != key}
        return diverges_on_model(replace(config, **others)) is not None

    key = next((k for k in changed if alone(k)), changed[0])
    rates = ", ".join(f"{k} {getattr(config, k):g}" for k in RATES)
    raise TrainingConfigError(key, getattr(config, key), f"rates the update does not diverge with on {config.scenario}'s "
                                                         f"error model (trained there at {rates}, {why})")


def settled(means: list[Array], window: int, tolerance: float) -> bool:
    """The recipe's stopping rule on the mean actor's weights after each episode so far (`means`): its
    `window`-episode moving average moved by less than `tolerance` (relative); never if `tolerance` is 0."""
    if tolerance <= 0 or len(means) < 2 * window:
        return False
    now, before = np.mean(means[-window:], axis=0), np.mean(means[-2 * window : -window], axis=0)
    return bool(np.linalg.norm(now - before) < tolerance * np.linalg.norm(before))
