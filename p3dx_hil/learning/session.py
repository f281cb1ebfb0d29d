"""Learning by experience on the config's robots: episodes of the paper's algorithm through `FormationEnv`.

A learn config is a run config (the robots, the controlled points, the clamp, the supervisor, the
records) with a `learning` block: the training config's keys (the update's rates, the excitation, the
consensus weighting, the cost learned on and the benchmark, the start spread, the episodes and their
steps, the seed, the scenario whose error system judges the actor), plus `arena` and `reset`.

The learning folder (`--out DIR`) holds `episodes/episode-NNNN/` (each episode's run folder, as `run`
writes it), `episodes.csv` and `learning.mcap` (one record per episode: how it ended, its cost, every
agent's weights, their disagreement after the gossip, the actor's gains and cost over LQR),
`learned.npz` + `learned.json` (the agents' last good actor, written at the end and on every way out,
deployable as `controller: DIR/learned.npz`, with its provenance), `summary.json`, `learning.png`
(like the paper's Fig. 2g/2h) and `state.json` (where `--resume DIR` goes on from: the commit point, written
after an episode's other records, which `--resume` rewrites from it). A new session goes into a new or empty
folder only.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from controllers.actor_critic import equivalent_gains, gain_matrix, make_basis
from controllers.errors import TrainingConfigError
from controllers.experience import ConsensusLearner, EpisodeRecord, Heard, LearningStopped
from controllers.pretrained import load_pretrained, metadata_for, weight_arrays
from controllers.scenarios import get_scenario
from controllers.training import TrainingConfig, TrainingHistory, TrainingResult, check_rates, settled
from drivers.clock import Clock, SimClock
from drivers.errors import P3dxError
from p3dx_hil.agents.protocol import LearnerSays
from p3dx_hil.agents.transport import Transport
from p3dx_hil.config.file import ConfigError, Section, load_yaml
from p3dx_hil.config.run import RunConfig, parse_run_config
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.loop import RunResult
from p3dx_hil.core.signals import reason_of, uninterrupted
from p3dx_hil.core.stops import StopKind, kind_of
from p3dx_hil.learning.env import FormationEnv
from p3dx_hil.learning.placement import PLACEMENTS

# how the next episode's starts are reached (FormationEnv's placements): embedded robots start afresh there;
# a simulator's robots are moved there (SIM_SET_POSE); a real robot is put there by the operator ("manual")
# or driven there, one robot at a time, through the run loop ("drive", `p3dx_hil.learning.placement`)
RESETS = PLACEMENTS
LEARNED = "learned"  # learned.npz, learned.json


@dataclass(frozen=True)
class LearnConfig:
    """A run config and how to learn on its robots."""

    run: RunConfig
    training: TrainingConfig
    arena: tuple[float, float, float, float] | None = None  # x_min, y_min, x_max, y_max (m)
    reset: str = "auto"

    @property
    def source(self) -> str:
        return self.run.source


def load_learn_config(path: str | Path, controllers: list[str] | None = None) -> LearnConfig:
    """A learn config from YAML; every problem is one `ConfigError` naming the file and the key."""
    source = str(path)
    data = load_yaml(path)
    block = Section(data.pop("learning", {}), source, "learning")
    arena = block.vector("arena", 4) if block.has("arena") else None
    if arena is not None and not (arena[0] < arena[2] and arena[1] < arena[3]):
        raise block.error("arena", list(arena), "[x_min, y_min, x_max, y_max] with x_min < x_max, y_min < y_max")
    reset = block.string("reset", "auto", choices=RESETS)
    values = {k: v for k, v in block.data.items() if k not in ("arena", "reset")}
    run = parse_run_config(data, source, controllers)
    real = [rc.name for rc in run.robots if rc.simulator is False]
    if reset == "auto" and real:
        raise block.error("reset", reset, f"manual or drive: {', '.join(real)} told simulator: false cannot be moved "
                                          "by SIM_SET_POSE")
    try:
        training = TrainingConfig.from_dict(values)
        training.validate()
        size = get_scenario(training.scenario).size
        if size != len(run.robots):
            raise TrainingConfigError("scenario", training.scenario, f"a scenario of {len(run.robots)} robots, as the "
                                                                     f"config's robots (this one has {size})")
        _check_excitation(training, run)
        check_rates(training)  # last: it trains on the model (some 50 ms)
    except TrainingConfigError as exc:
        raise ConfigError(source, f"learning.{exc.key}", exc.found, exc.allowed) from None
    return LearnConfig(run, training, None if arena is None else (arena[0], arena[1], arena[2], arena[3]), reset)


def excitation_limit(training: TrainingConfig, run: RunConfig) -> tuple[float, float, str]:
    """The largest `excitation_amplitude` the clamp does not cut most of the time, the clamp's speed it is held to
    and which limit that is. The excitation is an acceleration; eq. 22 turns it into the controlled point's
    velocity, which the clamp bounds to v_max ahead and w_max * look_ahead sideways. Through the initial
    policy's closed loop (`u = -k_q e_q - k_p e_p` on one robot: e_p/a = s / (s^2 + k_p s + k_q)) the sinusoids
    move the point at `amplitude * sqrt(sum_k |H(j w_k)|^2 / 2)` RMS per axis; beyond the clamp's narrower speed
    the excitation alone pushes the commands past it most ticks, and a tick the clamp cut is not learned from.
    Measured (learn_two_robot, 2 x 200 ticks): 0.05 -> 77 % of ticks learned, 0.1 -> 53 %, 0.2 -> 22 %,
    0.3 -> 6 %, 1.0 -> none; this limit there is 0.12."""
    basis = make_basis(training.basis)
    k_q, k_p = equivalent_gains(gain_matrix(basis, basis.lift(np.array(training.initial_weights)), training.r_self))
    w = np.asarray(training.excitation_frequencies)
    gain = w / np.abs(k_q - w * w + 1j * k_p * w)
    sideways = run.limits.w_max * run.look_ahead
    speed, which = (sideways, "w_max x look_ahead, sideways") if sideways <= run.limits.v_max else (run.limits.v_max, "v_max")
    return speed / math.sqrt(float(gain @ gain) / 2), speed, which


def _check_excitation(training: TrainingConfig, run: RunConfig) -> None:
    limit, speed, which = excitation_limit(training, run)
    if training.excitation_amplitude > limit:
        raise TrainingConfigError("excitation_amplitude", training.excitation_amplitude,
                                  f"at most {limit:.4g} m/s^2 per sinusoid: more moves a controlled point, through the "
                                  f"initial policy, faster (RMS) than the clamp's {speed:g} m/s ({which}), so the clamp "
                                  "would cut most ticks and a cut tick is not learned from")


@dataclass
class LearnResult:
    """How a learning session ended and where its records are."""

    out_dir: Path
    records: list[EpisodeRecord]
    stopped: str | None  # why learning stopped before its episodes (a failed check), None if it did them all
    summary: dict[str, Any]


Progress = Callable[[EpisodeRecord, int], None]


def learn(
    config: LearnConfig,
    out_dir: str | Path,
    *,
    clock: Clock | None = None,
    episodes: int | None = None,
    initial: str | Path | None = None,
    resume: bool = False,
    listeners: tuple[Listener, ...] = (),
    progress: Progress | None = None,
    robot: str | None = None,
    peers: Transport | None = None,
) -> LearnResult:
    """Run the episodes (to `episodes`, default the config's) and write the learning folder as it goes.

    `initial`: a shipped or learned actor to fine-tune (its weights on every agent); None: the training
    config's initial (admissible) policy. `resume`: go on from `out_dir`'s `state.json`. With `robot` and
    `peers` this is one laptop's learner: it drives its robot and learns its own row, the others' states,
    errors, policy actions and weights coming over the transport every tick (gossip with what it heard)."""
    out = Path(out_dir)
    training = config.training
    total = episodes if episodes is not None else training.episodes
    state = _read_state(out) if resume else None
    if state is not None:
        learner = ConsensusLearner(training, _resumed_weights(out, state, config))
        records = [EpisodeRecord(**r) for r in state["records"]]
        _write_records(out, records)  # state.json is the commit point: a kill may have left the others ahead of it
    else:
        weights = None if initial is None else _weights_of(initial, config)
        _new_folder(out)
        out.mkdir(parents=True, exist_ok=True)
        learner = ConsensusLearner(training, weights)
        records = []
        (out / "config.json").write_text(json.dumps({"run": config.run.to_dict(), "learning": training.to_dict(),
                                                     "arena": config.arena, "reset": config.reset,
                                                     "from": None if initial is None else str(initial)}, indent=1))
    # lock-step: each episode on a fresh SimClock from t = 0 (FormationEnv's own), not one clock running on
    # across episodes, so an episode is a function of its seed alone and --resume goes on as if never stopped
    env = FormationEnv(config.run, steps=training.steps, clock=None if isinstance(clock, SimClock) else clock,
                       run_dir=out / "episodes", spread=(training.start_spread, training.start_heading),
                       arena=config.arena, cost=training.cost, listeners=listeners,
                       local=None if robot is None else [robot], peers=peers, placement=config.reset,
                       episode=len(records))
    dt, team = config.run.dt, env.team
    pinning = np.array([1.0 if rc.pinned else 0.0 for rc in config.run.robots])
    own = None if robot is None else team.index(robot)
    stopped: str | None = None
    identities: dict[str, Any] = {}
    last = len(records) if records and _settled(records, training) else total  # a resumed session may have settled
    try:
        for episode in range(len(records), last):
            learner.begin(episode, training.seed)
            _set_aside(out / "episodes" / f"episode-{episode + 1:04d}")  # a stopped session's unkept episode
            try:
                _, infos = env.reset(seed=training.seed * 1_000_003 + episode)
            except P3dxError as exc:  # the robots cannot start another episode: the first one's is a bad setup
                if not records:
                    raise
                stopped = f"episode {episode + 1} could not start: {exc}"
                break
            identities = _identities(env)  # who the robots are (the dead times below, once identified)
            start, cost, steps = learner.weights.copy(), 0.0, 0
            try:
                while env.agents:
                    errors, adjacency, a0 = _view(env, infos)
                    actions, u_pi = _act(env, learner, errors, adjacency, pinning, a0, infos, own, steps + 1, dt)
                    _obs, rewards, _, _, infos = env.step(actions)
                    steps += 1
                    clamped = any(infos[a]["clamped"] for a in env.possible_agents)
                    if own is not None:
                        learner.commanded(steps, clamped)  # the team learns from the tick once every agent said it
                    elif not clamped:
                        learner.update(errors, adjacency, pinning, a0, u_pi)
                    cost -= sum(rewards.values()) * dt
                if own is not None:  # the last ticks' updates, once the others' last messages are in
                    learner.finish_episode(own, _heard(team, env.last_said(config.run.stale_after)), pinning)
                learner.end_episode()
            except LearningStopped as exc:
                stopped = str(exc)
                env.close()
            identities = _identified(identities, env.result)
            ended = env.stop_reason or ""
            if own is not None and kind_of(ended) is StopKind.STALE_LINK and set(getattr(ended, "robots", ())) - {robot}:
                # the other agent vanished (killed, unplugged) and may not have recorded this episode: it is not
                # kept, so that both resume from the same one
                learner.weights = start
                stopped = f"episode {episode + 1}: {ended}"
                break
            record = learner.record(episode + 1, steps, ended, cost)
            records.append(record)
            _write_episode(out, learner, records)
            if progress is not None:
                progress(record, total)
            stopped = stopped or _idle(records, total, config.run)
            if stopped or _settled(records, training):
                break
    except BaseException as exc:  # a signal, a fault: the robots stop and the session's records say why
        stopped = reason_of(exc)
        raise
    finally:
        with uninterrupted():  # a second signal must not cut the stop or the records short
            env.close(stopped or "closed")
            if records:  # also on the way out of a signal: the weights so far are deployable
                _write_actor(out, learner, config, records, identities)
            summary = _summary(out, config, learner, records, stopped, identities)
    _figure(out, training, records)
    return LearnResult(out, records, stopped, summary)


def _view(env: FormationEnv, infos: dict[str, dict[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The team's local errors (N, 4), its graph (N, N) and the reference acceleration at each of the env's
    agents' time (N, 2), as the env's state and infos give them."""
    team, agents = env.team, env.possible_agents
    a0 = np.zeros((len(team), 2))
    for a in agents:
        a0[team.index(a)] = infos[a]["reference_acceleration"]
    return env.state().reshape(-1, 4), infos[agents[0]]["graph"], a0


def _act(env: FormationEnv, learner: ConsensusLearner, errors: np.ndarray, adjacency: np.ndarray, pinning: np.ndarray,
         a0: np.ndarray, infos: dict[str, dict[str, Any]], own: int | None, tick: int,
         dt: float) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """This tick's actions of the env's agents and the actors' alone: every agent's (one process), or this
    laptop's agent's, after the team's update of the ticks every agent has said (its weights and policy
    action shared for the others)."""
    team, agents, t = env.team, env.possible_agents, (tick - 1) * dt
    if own is None:
        u, u_pi = learner.act(errors, t)
        return {a: u[team.index(a)] for a in agents}, u_pi
    heard = _heard(team, infos[agents[0]].get("neighbours", {}))
    u_own, u_pi = learner.step_agent(own, errors, adjacency, pinning, a0, t, heard, tick)
    env.share(agents[0], LearnerSays(tuple(map(float, learner.weights[own])), learner.updated_through,
                                     (float(u_pi[0]), float(u_pi[1]))))
    return {agents[0]: u_own}, u_pi


def _heard(team: Sequence[str], neighbours: Mapping[str, list[Heard]]) -> dict[int, list[Heard]]:
    """The neighbours' messages (`FormationEnv`'s `info["neighbours"]`) by the learner's rows."""
    return {team.index(n): said for n, said in neighbours.items()}


def _weights_of(actor: str | Path, config: LearnConfig) -> np.ndarray:
    """Every agent's [critic | actor] rows from a shipped or learned actor (its mean actor and critic), for as many
    robots as the config drives (`run` refuses the same mismatch of its `controller`)."""
    pretrained = load_pretrained(actor)
    training, robots = config.training, len(config.run.robots)
    row = np.concatenate([pretrained.critic.mean(0), pretrained.actor.mean(0)])
    if pretrained.config.basis != training.basis:
        raise ConfigError(str(actor), "basis", pretrained.config.basis, f"the learn config's basis {training.basis}")
    scenario = pretrained.scenario
    if scenario.size != robots:
        raise ConfigError("--from", "", str(actor), f"an actor for the {robots} robots of {config.source} "
                                                    f"(its scenario {scenario.name} has {scenario.size})")
    return np.tile(row, (robots, 1))


# what a learning folder holds: a folder holding any of these is a session's (or what is left of one)
SESSION_FILES = ("state.json", "config.json", "episodes.csv", "learning.mcap", "summary.json", "episodes")


def _new_folder(out: Path) -> None:
    """A new session goes into a new or empty folder: never over another session's records (nor mixed with them)."""
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", "", str(out), "a folder for the learning session, not a file")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if (out / "state.json").is_file():
        raise ConfigError("--out", "", str(out), f"a new or empty folder: it holds a learning session (go on with "
                                                 f"--resume {out}, or choose another --out)")
    held = sorted(p.name for p in out.iterdir())
    session = [name for name in SESSION_FILES if name in held]
    listed = ", ".join(held[:3]) + (", ..." if len(held) > 3 else "")
    what = f"a stopped session's {', '.join(session)}" if session else f"other files ({listed})"
    raise ConfigError("--out", "", str(out), f"a new or empty folder: it holds {what}")


def _resumed_weights(out: Path, state: dict[str, Any], config: LearnConfig) -> np.ndarray:
    weights = np.array(state["weights"], dtype=float)
    robots = len(config.run.robots)
    if weights.ndim != 2 or len(weights) != robots:
        raise ConfigError("--resume", "", str(out), f"a learning folder of the {robots} robots of {config.source} "
                                                    f"(its state.json holds {len(weights)} agents' weights)")
    return weights


IDLE_EPISODES = 3  # episodes in a row that learned from no tick end a session: the setup cannot learn


def _idle(records: list[EpisodeRecord], total: int, run: RunConfig) -> str | None:
    """Why the session stops if its last episodes learned from no tick (the clamp cut a command of every one):
    IDLE_EPISODES in a row, or every episode of a shorter session. One such episode alone may be bad luck (a start
    far off its place, a short episode); several are the clamp, the excitation or the robots."""
    idle = next((k for k, r in enumerate(reversed(records)) if r.learned), len(records))
    if idle < min(IDLE_EPISODES, total):
        return None
    first, last = records[-idle].episode, records[-1].episode
    which = f"episode {last}" if idle == 1 else f"episodes {first}-{last}"
    return (f"{which} learned from no tick: the clamp (v_max {run.limits.v_max:g} m/s, w_max {run.limits.w_max:g} "
            "rad/s) cut a command of every one; nothing would be learned")


def _identities(env: FormationEnv) -> dict[str, Any]:
    """Who the robots said they were, and the dead times the episode identified."""
    return {name: asdict(robot) for name, robot in env.identities().items()}


def _identified(identities: dict[str, Any], result: RunResult | None) -> dict[str, Any]:
    """The robots as the episode began, with the dead times its run identified by its end."""
    links = result.summary.get("links", {}) if result is not None else {}
    return {name: {**robot, "dead_time_s": links.get(name, {}).get("dead_time_s", robot["dead_time_s"])}
            for name, robot in identities.items()}


def _set_aside(folder: Path) -> None:
    """Rename a run folder of an episode that was not kept, so that the episode's new run has the name."""
    if folder.exists():
        k = 1
        while folder.with_name(f"{folder.name}.interrupted-{k}").exists():
            k += 1
        folder.rename(folder.with_name(f"{folder.name}.interrupted-{k}"))


def _read_state(out: Path) -> dict[str, Any]:
    path = out / "state.json"
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, NotADirectoryError):
        raise ConfigError(str(out), "--resume", str(out), "a learning folder with a state.json (from p3dx-hil learn)") from None
    except ValueError as exc:
        raise ConfigError(str(path), "", "not JSON", f"the state learn writes ({exc})") from None


def _write_episode(out: Path, learner: ConsensusLearner, records: list[EpisodeRecord]) -> None:
    """The episodes so far (episodes.csv, learning.mcap), then the weights and records to resume from: state.json,
    written last, is the commit point (an episode is kept once it is in), and each file is replaced whole, so a kill
    at any instant leaves every file whole and the others at most one episode ahead of it (`--resume` rewrites them
    from it)."""
    _write_records(out, records)
    _atomic(out / "state.json", json.dumps({"weights": learner.weights.tolist(),
                                            "records": [asdict(r) for r in records]}))


def _write_records(out: Path, records: list[EpisodeRecord]) -> None:
    """episodes.csv and learning.mcap of `records`, each rewritten whole (a few hundred small rows)."""
    rows = [r.row() for r in records]
    tmp = out / ".episodes.csv.tmp"
    with tmp.open("w", newline="") as f:
        if rows:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    os.replace(tmp, out / "episodes.csv")
    _append_mcap(out / "learning.mcap", records)


def _history(records: list[EpisodeRecord]) -> TrainingHistory:
    return TrainingHistory(
        actor_sum=np.array([r.actor_sum for r in records]), critic_sum=np.array([r.critic_sum for r in records]),
        actor_disagreement=np.array([r.disagreement for r in records]),
        critic_disagreement=np.array([r.disagreement for r in records]),
        collisions=np.array([r.ended not in ("completed", "reset") for r in records]),
        steps=np.array([r.steps for r in records]), cost_ratio=np.array([r.cost_over_lqr for r in records]),
    )


def _write_actor(out: Path, learner: ConsensusLearner, config: LearnConfig, records: list[EpisodeRecord],
                 identities: dict[str, Any]) -> None:
    """learned.npz and its JSON: loadable by `load_pretrained`, so a run config can deploy it."""
    f = learner.size
    weights = learner.good
    result = TrainingResult(config.training, weights[:, :f].copy(), weights[:, f:].copy(), _history(records),
                            np.zeros((0, weights.shape[0], 2)), np.zeros((0, 2)))
    metadata = metadata_for(result, LEARNED)
    metadata["learned_on"] = {"config": config.run.to_dict(), "source": config.source, "robots": identities,
                              "episodes": len(records), "arena": config.arena, "reset": config.reset,
                              "host": platform.node()}
    arrays = weight_arrays(result)
    tmp = out / f".{LEARNED}.tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, out / f"{LEARNED}.npz")
    _atomic(out / f"{LEARNED}.json", json.dumps(metadata, indent=1) + "\n")


def _summary(out: Path, config: LearnConfig, learner: ConsensusLearner, records: list[EpisodeRecord],
             stopped: str | None, identities: dict[str, Any]) -> dict[str, Any]:
    last = records[-1] if records else None
    summary = {
        "episodes": len(records),
        "settled": bool(records) and not stopped and _settled(records, config.training),  # the stop rule ended it
        "stopped": stopped,
        "cost_over_lqr": float(learner.cost_over_lqr()),  # on the formation's graph, as `train` reports it
        "cost_over_lqr_start": float(learner.cost_over_lqr("start")),  # on the starts' graph (a star on 4 robots)
        "weight_disagreement": learner.disagreement(),
        "k_q": last.k_q if last else math.nan,
        "k_p": last.k_p if last else math.nan,
        "ended": _ended(records),
        "robots": identities,
        "learned": str(out / f"{LEARNED}.npz"),
    }
    _atomic(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


def _settled(records: list[EpisodeRecord], training: TrainingConfig) -> bool:
    """`train`'s stop rule (the recipe's: the mean actor's moving average settled) on the episodes so far. Every
    agent holds the team's weights (one laptop's too: it forms the team's update), so all stop at one episode."""
    f = len(records[0].weights[0]) // 2
    means = [np.asarray(r.weights)[:, f:].mean(0) for r in records]
    return settled(means, training.stop_window, training.stop_tolerance)


def _ended(records: list[EpisodeRecord]) -> dict[str, int]:
    """How many episodes ended which way: completed, the safety distance, the arena, a stale link, or the
    stop reason's first words for any other (the full reasons are in episodes.csv)."""
    def kind(reason: str) -> str:
        for marker, name in (("safety distance", "safety distance"), ("left the arena", "arena"),
                             ("stale link", "stale link")):
            if marker in reason:
                return name
        return reason.split(":", 1)[0]

    kinds = [kind(r.ended) for r in records]
    return {k: kinds.count(k) for k in sorted(set(kinds))}


def _figure(out: Path, training: TrainingConfig, records: list[EpisodeRecord]) -> None:
    """Like the paper's Fig. 2g/2h: the weight sums per agent and their disagreement, per episode."""
    if not records:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    episodes = [r.episode for r in records]
    axes[0].plot(episodes, [r.actor_sum for r in records])
    axes[0].plot(episodes, [r.critic_sum for r in records], "--")
    axes[0].set(title="sum of each agent's weights (actor -, critic --)", xlabel="episode")
    axes[1].semilogy(episodes, np.maximum([r.disagreement for r in records], 1e-17))
    axes[1].set(title="max ||W_i - W_j|| after the gossip", xlabel="episode")
    axes[2].plot(episodes, [r.cost_over_lqr for r in records])
    axes[2].set(title="cost over the centralised LQR", xlabel="episode")
    fig.suptitle(f"learned on the robots ({training.scenario}): k_q={records[-1].k_q:.3f}, k_p={records[-1].k_p:.3f}")
    fig.tight_layout()
    fig.savefig(out / "learning.png", dpi=100)
    plt.close(fig)


def _append_mcap(path: Path, records: list[EpisodeRecord]) -> None:
    """The episodes so far as `/learning/episode` messages (rewritten whole: a few hundred small records)."""
    from mcap.writer import Writer

    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("p3dx_hil.LearningEpisode", "jsonschema",
                                        json.dumps({"type": "object"}).encode())
        channel = writer.register_channel("/learning/episode", "json", schema)
        for r in records:
            ns = r.episode * 1_000_000_000
            writer.add_message(channel, log_time=ns, publish_time=ns, data=json.dumps(asdict(r)).encode())
        writer.finish()
    os.replace(tmp, path)


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def with_overrides(config: LearnConfig, steps: int | None) -> LearnConfig:
    """The config with `--steps` applied (each episode's ticks)."""
    if steps is None:
        return config
    if steps < 1:
        raise ConfigError("--steps", "", steps, "an integer >= 1")
    return replace(config, training=replace(config.training, steps=steps))
