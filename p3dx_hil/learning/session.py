"""Learning by experience on the config's robots: episodes of the paper's algorithm through `FormationEnv`
(`learn`). The learn config is `p3dx_hil.config.learn`'s; the learning folder it writes, `p3dx_hil.learning.records`'.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controllers.experience import ConsensusLearner, EpisodeRecord, Heard, LearningStopped, excitation_scale
from controllers.pretrained import load_pretrained
from drivers.clock import Clock, SimClock
from drivers.errors import P3dxError
from p3dx_hil.agents.protocol import WHOLE, LearnerSays, Part
from p3dx_hil.config.file import ConfigError
from p3dx_hil.config.learn import LearnConfig
from p3dx_hil.config.run import RunConfig
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.loop import RunResult
from p3dx_hil.core.signals import reason_of, uninterrupted
from p3dx_hil.core.stops import SAFETY_DISTANCE, kind_of, lost_of
from p3dx_hil.learning.env import FormationEnv
from p3dx_hil.learning.records import (
    figure,
    new_folder,
    read_state,
    resumed_weights,
    set_aside,
    settled_on,
    write_actor,
    write_episode,
    write_records,
    write_summary,
)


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
    part: Part = WHOLE,
) -> LearnResult:
    """Run the episodes (to `episodes`, default the config's) and write the learning folder as it goes.

    `initial`: a shipped or learned actor to fine-tune (its weights on every agent); None: the training
    config's initial (admissible) policy. `resume`: go on from `out_dir`'s `state.json`. With `part` an agent's
    (`Part.agent(robot, transport)`) this is one laptop's learner: it drives its robot and learns its own row,
    the others' states, errors, policy actions and weights coming over the transport every tick (gossip with
    what it heard)."""
    out = Path(out_dir)
    training = config.training
    total = episodes if episodes is not None else training.episodes
    state = read_state(out) if resume else None
    look_ahead = config.run.look_ahead if part.peers is not None else None  # one laptop's: the agreed graph
    if state is not None:
        learner = ConsensusLearner(training, resumed_weights(out, state, config), look_ahead=look_ahead)
        records = [EpisodeRecord(**r) for r in state["records"]]
        write_records(out, records)  # state.json is the commit point: a kill may have left the others ahead of it
    else:
        weights = None if initial is None else _weights_of(initial, config)
        new_folder(out)
        out.mkdir(parents=True, exist_ok=True)
        learner = ConsensusLearner(training, weights, look_ahead=look_ahead)
        records = []
        (out / "config.json").write_text(json.dumps({"run": config.run.to_dict(), "learning": training.to_dict(),
                                                     "arena": config.arena, "reset": config.reset,
                                                     "from": None if initial is None else str(initial)}, indent=1))
    # lock-step: each episode on a fresh SimClock from t = 0 (FormationEnv's own), not one clock running on
    # across episodes, so an episode is a function of its seed alone and --resume goes on as if never stopped
    env = FormationEnv(config.run, steps=training.steps, clock=None if isinstance(clock, SimClock) else clock,
                       run_dir=out / "episodes", spread=(training.start_spread, training.start_heading),
                       arena=config.arena, cost=training.cost, listeners=listeners,
                       part=part, placement=config.reset, spacing_bound=config.spacing_bound,
                       stop_cost=0.0,  # the records: the episodes' own cost
                       episode=len(records))
    dt, team = config.run.dt, env.team
    pinning = np.array([1.0 if rc.pinned else 0.0 for rc in config.run.robots])
    robot = part.robots[0] if part.robots is not None else None
    own = None if robot is None else team.index(robot)
    stopped: str | None = None
    identities: dict[str, Any] = {}
    last = len(records) if records and settled_on(records, training) else total  # a resumed session may have settled
    try:
        for episode in range(len(records), last):
            learner.begin(episode, training.seed, _excitation(records, config))
            set_aside(out / "episodes" / f"episode-{episode + 1:04d}")  # a stopped session's unkept episode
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
                    if own is not None and any("stop" in infos[a] for a in env.possible_agents):
                        # a stop (the team's completion too) sent no command of this tick, and its message was a
                        # stop's, which no agent learns from: none forms this tick's update
                        learner.discard(steps)
                    elif own is not None:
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
            if own is not None and lost_of(ended):
                # an agent vanished (killed, unplugged; found by this agent or said by another with its stop, even of
                # this one, frozen a while) and may not have recorded this episode: no agent keeps it, so that all
                # resume from the same one
                learner.weights = start
                stopped = f"episode {episode + 1}: {ended}"
                break
            if own is not None:  # one laptop's agent: the team's cost, the same on every agent (its own is a share)
                cost = env.team_cost() or cost
            kind = kind_of(env.stop_reason)
            record = learner.record(episode + 1, steps, ended, cost, _spacing(env.result), kind.value if kind else "")
            records.append(record)
            write_episode(out, learner, records)
            if progress is not None:
                progress(record, total)
            stopped = stopped or _idle(records, total, config.run) or _near_misses(records, config.safety_stops)
            if stopped or settled_on(records, training):
                break
    except BaseException as exc:  # a signal, a fault: the robots stop and the session's records say why
        stopped = reason_of(exc)
        raise
    finally:
        with uninterrupted():  # a second signal must not cut the stop or the records short
            env.close(stopped or "closed")
            if records:  # also on the way out of a signal: the weights so far are deployable
                write_actor(out, learner, config, records, identities)
            summary = write_summary(out, config, learner, records, stopped, identities)
    figure(out, training, records)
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
    u_own, u_pi = learner.step_agent(own, errors, adjacency, pinning, a0, t, heard, tick, infos[agents[0]].get("pose"))
    env.share(agents[0], LearnerSays(tuple(map(float, learner.weights[own])), learner.updated_through,
                                     (float(u_pi[0]), float(u_pi[1])), (float(a0[own][0]), float(a0[own][1]))))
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


def _excitation(records: list[EpisodeRecord], config: LearnConfig) -> float:
    """The next episode's fraction of the excitation: whole, or shrinking as the mean actor settles (the config's
    `excitation_schedule`)."""
    if config.excitation_schedule is None:
        return 1.0
    f = len(records[0].weights[0]) // 2 if records else 0
    means = [np.asarray(r.weights)[:, f:].mean(0) for r in records[-2:]]
    return excitation_scale(means, *config.excitation_schedule)


def _spacing(result: RunResult | None) -> float:
    """The episode's RMS separation error: the true one where a simulator gave it, else the odometric one."""
    summary = result.summary if result is not None else {}
    errors = summary.get("true_separation_error") or summary.get("separation_error") or {}
    rms = errors.get("all", {}).get("rms_m")
    return math.nan if rms is None else float(rms)


def _near_misses(records: list[EpisodeRecord], limit: int) -> str | None:
    """Why the session ends if its last `limit` episodes all ended on the safety distance, else None."""
    last = records[-limit:]
    if len(last) < limit or not all(SAFETY_DISTANCE in r.ended for r in last):
        return None
    return (f"episodes {last[0].episode}-{last[-1].episode} ended on the safety distance, {limit} in a row "
            f"(learning.safety_stops): the robots are stopped for good; the last: {last[-1].ended}")


def _identities(env: FormationEnv) -> dict[str, Any]:
    """Who the robots said they were, and the dead times the episode identified."""
    return {name: asdict(robot) for name, robot in env.identities().items()}


def _identified(identities: dict[str, Any], result: RunResult | None) -> dict[str, Any]:
    """The robots as the episode began, with the dead times its run identified by its end."""
    links = result.summary.get("links", {}) if result is not None else {}
    return {name: {**robot, "dead_time_s": links.get(name, {}).get("dead_time_s", robot["dead_time_s"])}
            for name, robot in identities.items()}


