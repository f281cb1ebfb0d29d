"""The formation as a PettingZoo `ParallelEnv`: the robots of a run config, driven by any learner's actions.

It is the run loop (`p3dx_hil.core.loop.Experiment`), not a copy: the same robots, filter, reference, dead-time
prediction, controlled points, eq. 22, clamp, safety supervisor and run folder as `p3dx-hil run`; an
episode is one run of it, and `step` is one tick with the agents' actions in place of the policy's.

- Agents: the config's robot names.
- Observation of agent i, a Box of `4 + 5 (N - 1)` floats: its own local error (eq. 3) and each other robot's if
  it is a neighbour on the range graph now; reward: `-r_i` of eq. 5 on the tick acted on; info per agent (
  `p3dx_hil.learning.outcome`, which forms the three). `state()`: every robot's local error, stacked (`state_space`).
- Action of agent i: `u_i`, the acceleration (m/s^2, world frame) of robot i's controlled point (eq. 22 turns
  `p_i + u_i dt` into `(v, omega)`), in a Box of +/- `min(v_max, w_max l) / (dt sqrt 2)` per axis
  (`p3dx_hil.learning.actions.action_bound`: what takes a standing point to the clamp's narrower speed in a
  tick). The clamp still bounds every command, inside the box or not; a non-finite action stops the robots,
  as a non-finite controller output, and counts as 0 in the reward (the robots did not take it). A bad action
  (not a dict, an unknown agent, a shape other than (2,)) is a `BadAction` naming the agent, before any robot
  moves; the episode goes on.
- Termination: a safety stop (the supervisor's: collision distance, a stale link, a fault, what the SIPs
  report), a robot leaving the `arena` or the spacing bound passed; truncation: the episode's `steps` (or another
  laptop's agent's last one: the team's completion, `info["stop_kind"] == "completed"`). A stop ends the episode
  with a charge (`p3dx_hil.learning.stopcost`): each agent pays `stop_cost` for every step the episode had left,
  by default the worst tick of standing still: crashing never pays, no early end beats holding the formation. An
  ending step's observation is of the tick after it (where its actions led: the robots read once more, or, after
  a stop, standing where they were stopped), not of the tick acted on.

`reset(seed, options)` starts a new episode. Embedded robots are started afresh each episode, at starts
drawn from the config (its start poses plus a seeded spread; `options={"starts": [[x, y, theta], ...]}`
gives them exactly, `options={"emulator_seed": n}` the emulators' noise seed), placed there by
SIM_SET_POSE as every simulated run is; so `reset(seed=s)` twice gives the same episode under the same
actions. Each episode is recorded in its own run folder, `RUN_DIR/episode-NNNN/` (`record=False`: none); a second
env given a live env's RUN_DIR records in `RUN_DIR/env-N/` (`p3dx_hil.learning.building.RunDirs`).

A copy (`copy.deepcopy`, pickle, cloudpickle: SuperSuit's `concat_vec_envs_v1` makes them) is a new env built as
this one was, not yet reset: it holds no robot of this one's, records under `RUN_DIR/copy-N/` and draws from its
own seed (`seed + 1000003 N`): copies never write over each other's episodes nor run the same ones.
"""

from __future__ import annotations

import logging
import math
import numbers
import weakref
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

try:
    from gymnasium import spaces
    from pettingzoo import ParallelEnv
except ImportError as exc:  # the core package does not need them
    from p3dx_hil.config.file import MissingExtra

    raise MissingExtra("FormationEnv and learn need pettingzoo and gymnasium: pip install -e '.[rl]'") from exc

from controllers.experience import Heard
from controllers.homing import GAINS, HomingGains
from controllers.learning import PAPER_COST, CostWeights
from drivers.clock import Clock, SimClock, WallClock
from p3dx_hil.agents.protocol import WHOLE, LearnerSays, Part
from p3dx_hil.compose.runner import open_experiment
from p3dx_hil.config.learn import LearnConfig
from p3dx_hil.config.run import RunConfig
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.loop import Experiment, RunResult, Sensed
from p3dx_hil.core.schedule import OneDecision
from p3dx_hil.core.signals import Terminated, reason_of, terminating
from p3dx_hil.core.stops import COMPLETED, RESET, StopKind, kind_of
from p3dx_hil.learning import teamcost
from p3dx_hil.learning.actions import action_bound, check_actions
from p3dx_hil.learning.building import COPIES, RUN_DIRS, UnknownAgent, claim_copy_dir, new_run_dir, run_config_of
from p3dx_hil.learning.closing import close_at_exit
from p3dx_hil.learning.errors import EpisodeOver
from p3dx_hil.learning.frame import render
from p3dx_hil.learning.observation import observations
from p3dx_hil.learning.outcome import StepOutcomes
from p3dx_hil.learning.placement import RobotIdentity, SessionRobots, episode_config, identities
from p3dx_hil.learning.stopcost import standing_charge

__all__ = ["EpisodeOver", "FormationEnv", "RobotIdentity", "observations"]  # observations: as the env forms them

if TYPE_CHECKING:
    from p3dx_hil.compose.embedded import EmbeddedFleet

RENDER_MODES = ("ansi", "rgb_array")  # "human" would need a window: make a video of rgb_array's frames
log = logging.getLogger(__name__)
# stops that end only an episode of a persistent session (robots paused, then placed, enabled): learning has near misses
EPISODE_STOPS = frozenset({StopKind.SAFETY_DISTANCE})


class FormationEnv(ParallelEnv):
    """The robots of a run config as a multi-agent RL environment (see the module's docstring)."""

    metadata = {"name": "p3dx_formation_v0", "render_modes": list(RENDER_MODES), "render_fps": 10,  # noqa: RUF012 - ParallelEnv's attribute
                "is_parallelizable": True}

    def __init__(
        self,
        config: RunConfig | LearnConfig | str | Path | None = None,
        *,
        robots: int | None = None,
        steps: int | None = None,
        seed: int | None = None,
        record: bool = True,
        run_dir: str | Path | None = None,
        render_mode: str | None = None,
        stop_cost: float | None = None,
        clock: Clock | None = None,
        spread: tuple[float, float] | None = None,
        arena: tuple[float, float, float, float] | None = None,
        cost: CostWeights | None = None,
        listeners: Sequence[Listener] = (),
        part: Part = WHOLE,
        persistent: bool | None = None,
        placement: str = "auto",
        ask: Callable[[str], object] = input,
        homing: HomingGains = GAINS,
        episode: int = 0,
        spacing_bound: tuple[float, int] | None = None,
    ) -> None:
        """`config`: a run config or a learn config (a path or the loaded value; a learn config also gives
        `steps`, `spread`, `arena` and `cost` unless they are given here), None: the packaged two embedded robots;
        `robots=N`: N embedded robots in a line 1 m apart (`p3dx_hil.learning.formations`, on `config`'s settings).
        `steps`: ticks per episode (an integer >= 1; default the config's); `seed`: the first reset's starts and
        noise unless `reset(seed=...)` says otherwise; `record`: write each episode's run folder under `run_dir`
        (default a new `runs/<stamp>-env/`), or (False) keep only its summary in memory; `render_mode`: None,
        "ansi" (one line) or "rgb_array" (a top-down picture, `p3dx_hil.learning.frame`); `stop_cost`: what a stop
        charges each agent per step left (None: the worst tick of standing still, `p3dx_hil.learning.stopcost`;
        0: nothing). `spread` (default (0.3 m, pi/8)): the starts' seeded spread about the config's start poses,
        (m, rad), uniform in +/-; `arena` (x_min, y_min, x_max, y_max, m): a robot's filtered position outside it
        ends the episode; `cost`: eq. 5's weights (default the paper's);
        `clock`: None runs embedded robots lock-step on a `SimClock` (a new one each episode) and any other on
        the wall clock. `persistent` (None: unless every robot is embedded and none is told `simulator: false`)
        keeps the robots connected from episode to episode (a simulator that takes one client per run, a real
        robot): an episode's end leaves them standing, enabled, and the next one's starts are reached by
        `placement`: "auto", SIM_SET_POSE on a simulator, or "manual", the operator puts each robot there
        (`ask` says where and waits for Enter), or "drive", each robot driven there by `homing`
        (`p3dx_hil.learning.placement`; for the first episode from where it stands at connect, the config's start pose).
        With `part` one laptop's (`Part.agent(robot, transport)`, a transport to the other laptops' agents),
        its agents are its robots, the others' states and errors come in their agents'
        messages (`info["neighbours"]` has each one's last messages of this episode, oldest first, as
        `controllers.experience.Heard`: the tick each is of, its error, action, weights and whether the clamp cut
        it), in real time. `episode`: how many episodes a resumed session has run (the next is `episode + 1`)."""
        self._recipe = {k: v for k, v in locals().items() if k not in ("self", "__class__")}
        run, learn = run_config_of(config, robots)
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 1):
            raise ValueError(f"FormationEnv(steps={steps!r}): ticks per episode, an integer >= 1")
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"FormationEnv(render_mode={render_mode!r}): one of {', '.join(RENDER_MODES)}, or None")
        if stop_cost is not None and not (math.isfinite(stop_cost) and stop_cost >= 0):
            raise ValueError(f"FormationEnv(stop_cost={stop_cost!r}): a cost per step left, a finite number >= 0")
        if learn is not None:
            steps = learn.training.steps if steps is None else steps
            spread = (learn.training.start_spread, learn.training.start_heading) if spread is None else spread
            arena = learn.arena if arena is None else arena
            cost = learn.training.cost if cost is None else cost
        if not record:  # no wire capture either
            run = replace(run, record=replace(run.record, capture=False))
        self.config = replace(run, steps=int(steps)) if steps is not None else run
        self.record = record
        lockstep = all(r.embedded for r in self.config.robots) and part.peers is None
        # an embedded robot told `simulator: false` stands for a real one: it is not started afresh each episode
        started_afresh = all(r.embedded and r.simulator is not False for r in self.config.robots)
        self.persistent = not started_afresh if persistent is None else persistent
        # each episode at t = 0 (the same episode for the same seed), unless the session's robots hold the clock
        self._fresh_clock = clock is None and lockstep and not self.persistent
        self.clock = clock if clock is not None else (SimClock() if lockstep else WallClock())
        self.run_dir = Path(run_dir) if run_dir is not None else (
            new_run_dir(self.config) if record else Path(self.config.record.out_dir) / "unrecorded")
        # a recording env's run folder its own until its close (`RunDirs`: where another env's, a subfolder)
        self.run_dir = RUN_DIRS.claim(self.run_dir) if record else self.run_dir
        self._claimed = [self.run_dir] if record else []
        self.spread = (0.3, math.pi / 8) if spread is None else spread
        self.arena, self.cost = arena, PAPER_COST if cost is None else cost
        self.spacing_bound = spacing_bound
        self.listeners, self.render_mode = tuple(listeners), render_mode
        self.team = [r.name for r in self.config.robots]  # every robot of the formation, the controller's rows
        self.part, self.peers = part, part.peers
        self.possible_agents = part.local(self.team)
        self._rows = [self.team.index(a) for a in self.possible_agents]
        self.agents: list[str] = []
        self._share: dict[str, LearnerSays] = {}
        n = len(self.team)
        self.action_bound = action_bound(self.config)
        self._obs_size = 4 + 5 * (n - 1)
        self._observation_spaces = {a: spaces.Box(-np.inf, np.inf, (self._obs_size,), np.float32) for a in self.possible_agents}
        self._action_spaces = {a: spaces.Box(-self.action_bound, self.action_bound, (2,), np.float32)
                               for a in self.possible_agents}
        self.state_space = spaces.Box(-np.inf, np.inf, (4 * n,), np.float64)
        self._stop_cost = stop_cost  # None: computed at the first stop
        self.episode = episode  # episodes run before (a resumed session's): the next reset runs episode + 1
        self.episode_cost = 0.0  # this episode's cost of the env's agents so far: sum over ticks of their r_i dt
        self.experiment: Experiment | None = None
        self.fleet: EmbeddedFleet | None = None  # the episode's embedded robots (their firmware logs)
        self._stack = ExitStack()  # the episode's run
        # a persistent session's robots and how they reach each episode's starts
        self.session = SessionRobots(self.config, self.clock, self.run_dir, part, placement, ask, homing)
        self._sensed: Sensed | None = None
        self._seen: Sensed | None = None  # the last tick sensed, kept after the episode's end (state, render)
        self._rng = np.random.default_rng(seed)
        self.stop_reason: str | None = None
        self.result: RunResult | None = None  # the last episode's, once it has ended
        self._outcomes = StepOutcomes(self.team, self.possible_agents, self._rows, self.cost, self.peers, self.arena,
                                      spacing_bound)  # each step's observations, costs, infos and own ends
        self._signals, self._signals_held = ExitStack(), False  # the handlers `_guard` set
        # an env its owner never closed is closed at the interpreter's exit, its summary saying so
        self._live: list[Experiment | None] = [None]  # the episode's loop, for the close at exit to say why
        weakref.finalize(self, close_at_exit, self._live, self._stack, self.session, self._claimed)

    def observation_space(self, agent: str) -> spaces.Box:
        return self._observation_spaces[self._agent(agent)]

    def action_space(self, agent: str) -> spaces.Box:
        return self._action_spaces[self._agent(agent)]

    @property
    def stop_cost(self) -> float:
        """What a stop charges each agent per step left (the default computed once, at the first ask)."""
        if self._stop_cost is None:
            self._stop_cost = standing_charge(self.config, self.cost, self.config.steps)
        return self._stop_cost

    def _agent(self, agent: str) -> str:
        if agent not in self._observation_spaces:
            raise UnknownAgent(f"{agent!r}: no such agent of this FormationEnv (agents: {', '.join(self.possible_agents)})")
        return agent

    # -- copies ------------------------------------------------------------------------------------------

    def __getstate__(self) -> dict[str, Any]:
        """A copy is this env's recipe: a new env, built as this one was, not yet reset (see the module)."""
        return {**self._recipe, "run_dir": self.run_dir}

    def __setstate__(self, recipe: dict[str, Any]) -> None:
        recipe = dict(recipe)
        n = next(COPIES)
        if recipe["record"]:
            recipe["run_dir"], n = claim_copy_dir(Path(recipe["run_dir"]))
        if recipe["seed"] is not None:
            recipe["seed"] = int(recipe["seed"]) + 1_000_003 * n
        self.__init__(**recipe)  # type: ignore[misc]

    # -- episodes --------------------------------------------------------------------------------------

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        """A new episode: the last one closed (its robots stopped, its folder written), the robots placed
        at new starts, the loop started and sensed once."""
        self._end_episode(RESET, release=not self.persistent)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        config = episode_config(self.config, options or {}, self.spread, self._rng)
        self.episode += 1
        if self._fresh_clock:
            self.clock = SimClock()
        run_dir = self.run_dir / f"episode-{self.episode:04d}"
        try:
            if self.persistent:
                self.session.place(config, run_dir, self.episode, self.stop_reason)
            self.experiment, self.fleet = self._stack.enter_context(open_experiment(
                config, clock=self.clock, run_dir=run_dir, listeners=self.listeners, part=self.part,
                episode=self.episode, robots=self.session.robots, schedule=OneDecision(), record=self.record,
                episode_stops=EPISODE_STOPS if self.persistent else frozenset()))
            self._live[0] = self.experiment
            self._guard()
            self.experiment.start()
            self._sensed = self._seen = self.experiment.sense()
        except BaseException as exc:
            self._end_episode(reason_of(exc) if isinstance(exc, (KeyboardInterrupt, Terminated)) else "reset failed")
            raise
        self.agents = list(self.possible_agents)
        self.stop_reason = None
        self.episode_cost = 0.0
        return self._observe(), self._infos()

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """One tick with the agents' actions (a missing agent's: zero), then the next tick sensed; a bad action
        is a `BadAction` before anything moves (the episode goes on)."""
        experiment, sensed = self.experiment, self._sensed
        if experiment is None or sensed is None:
            raise EpisodeOver(f"FormationEnv.step after the episode ended ({self.stop_reason or 'not started'}); call reset()")
        u = check_actions(actions, self.possible_agents, self.team)
        share, self._share = self._share, {}
        names = self.possible_agents
        try:  # the whole step: a signal or a fault anywhere in it stops the robots before it goes on up
            reason = experiment.advance(u, share, stop_if=lambda: self._outcomes.out_of_bounds(experiment.last_tick))
            kind = kind_of(reason)  # another agent's last step (COMPLETED): the team's time ran out, no stop
            truncated = kind is StopKind.COMPLETED or (not reason and experiment.done)
            charged = bool(reason) and not truncated  # terminated
            costs = self._stage_costs(sensed, np.where(np.isfinite(u), u, 0.0))  # a non-finite u_i was not taken
            if charged:  # each step the episode had left, at the worst of standing still (`stopcost`)
                costs = costs + self.stop_cost * (self.config.steps - sensed.step)
            # the tick the actions led to: the next one sensed, or once more after the end (its observation)
            self._sensed = experiment.sensed if not (reason or truncated) else None
            self._seen = self._sensed or experiment.sense_after(stopped=bool(reason))
            rewards = -costs[self._rows]
            observations_ = self._observe()
            infos = self._infos()
            for info in infos.values() if reason or truncated else ():
                # SB3 bootstraps from SuperSuit's terminal_observation only where this says the time ran out
                info["TimeLimit.truncated"] = truncated
                if kind is not None:  # why (the team's completion too: this tick sent no command)
                    info.update(stop=str(reason), stop_kind=kind.value)
                if charged:
                    info["stop_cost"] = self.stop_cost * (self.config.steps - sensed.step)
        except BaseException as exc:
            self._end_episode(reason_of(exc))
            raise
        self.episode_cost += float(-sum(rewards)) * self.config.dt
        if reason or truncated:  # a safety stop halts the robots for good; its last step or the arena does not
            experiment.agents.cost = self.episode_cost  # said to the other agents with the stop
            self._end_episode(reason or COMPLETED, release=experiment.supervisor.halted or not self.persistent)
        self.agents = [] if (reason or truncated) else list(names)
        return (observations_, {a: float(r) for a, r in zip(names, rewards, strict=True)},
                dict.fromkeys(names, charged), dict.fromkeys(names, truncated), infos)

    def state(self) -> np.ndarray:
        """The global view for centralised critics: every robot's local error, stacked (4 N,), in float64 (as
        the agents' messages carry them); after an episode's end, of the tick its last step led to."""
        if self._seen is None:
            raise EpisodeOver("FormationEnv.state before the first reset()")
        return self._outcomes.team_errors(self.experiment, self._seen).ravel()

    def share(self, agent: str, said: LearnerSays) -> None:
        """What `agent`'s next message to the other laptops adds: a learner's weights and its actor's action."""
        self._share[agent] = said

    def identities(self) -> dict[str, RobotIdentity]:
        """Who this episode's robots said they are, where they are reached, and the dead time each runs on now."""
        return identities(self.experiment)

    def last_said(self, timeout: float) -> dict[str, list[Heard]]:
        """One laptop's agent after its episode: each other robot's messages of it (as `info["neighbours"]`),
        once its last one (its stop) has come or `timeout` s have passed (`p3dx_hil.learning.teamcost`)."""
        assert self.peers is not None, "an agent with peers"
        return teamcost.last_said(self.peers, self.team, self.possible_agents, self.episode, self.clock, timeout)

    def team_cost(self) -> float | None:
        """One laptop's agent after `last_said`: the team's cost of the episode, the same number on every laptop
        (its agents' `episode_cost` and each other agent's as its stop message said); None if one was not heard."""
        assert self.peers is not None, "an agent with peers"
        return teamcost.team_cost(self.peers, self.team, self.possible_agents, self.episode, self.episode_cost)

    def render(self) -> str | np.ndarray | None:
        """"ansi": one line of the last tick sensed; "rgb_array": a top-down picture of it (`frame.draw`); None
        before the first reset or without a render mode."""
        seen = self._seen
        if self.render_mode is None or seen is None:
            return None
        errors = self._outcomes.team_errors(self.experiment, seen)
        return render(self.render_mode, seen, errors, self.episode, self.config, self.arena)

    def close(self, reason: str = "closed") -> None:
        """Every robot stopped (VEL 0, RVEL 0, ENABLE 0, CLOSE) and the episode's folder closed, its summary
        saying `reason`; the signal handlers of `reset` given back."""
        try:
            self._end_episode(reason)
        finally:
            self.session.close()
            self._signals.close()
            self._signals_held = False
            RUN_DIRS.release(self._claimed)
        self.agents = []

    def _guard(self) -> None:
        """While the env holds robots, SIGTERM and SIGHUP raise `Terminated` in the owner's main thread, as
        Ctrl-C raises KeyboardInterrupt: a step's guard stops the robots, and a script that does not catch it
        exits with 143 / 129 and no traceback. A handler the owner set is left alone (`p3dx-hil learn`'s)."""
        if not self._signals_held:
            self._signals_held = True
            self._signals.enter_context(terminating(unless_handled=True))

    # -- inside ----------------------------------------------------------------------------------------

    def _end_episode(self, reason: str, release: bool = True) -> None:
        experiment, self.experiment, self._sensed = self.experiment, None, None
        self._live[0] = None  # an ended episode's loop is not kept (nor closed again at exit)
        if experiment is not None:
            try:
                self.result = experiment.close(reason, release=release)
                self.stop_reason = self.result.stop_reason
            finally:
                self._stack.close()
            if reason.startswith(("interrupted", "terminated")):
                log.warning("FormationEnv: %s: robots stopped; episode %d recorded in %s", reason, self.episode,
                            self.result.run_dir)

    def _stage_costs(self, sensed: Sensed, u: np.ndarray) -> np.ndarray:
        """`r_i` of eq. 5 for every agent on the tick acted on (its errors and graph, the given actions)."""
        return self._outcomes.costs(self.experiment, sensed, u)

    def _observe(self) -> dict[str, np.ndarray]:
        assert self._seen is not None
        return self._outcomes.observe(self.experiment, self._seen)

    def _infos(self) -> dict[str, dict[str, Any]]:
        return self._outcomes.infos(self.experiment, self._seen, self._sensed, self.episode)
