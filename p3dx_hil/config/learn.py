"""The learn config: a run config (the robots, the controlled points, the clamp, the supervisor, the records) with
a `learning` block: the training config's keys (the update's rates, the excitation, the consensus weighting, the
cost learned on and the benchmark, the start spread, the episodes and their steps, the seed, the scenario whose
error system judges the actor), plus `arena`, `reset` and `safety_stops`. Every value is checked against what can work before
a robot moves (`load_learn_config`): one `ConfigError` naming the file and the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from controllers.actor_critic import equivalent_gains, gain_matrix, make_basis
from controllers.errors import TrainingConfigError
from controllers.scenarios import get_scenario
from controllers.training import TrainingConfig, check_rates
from p3dx_hil.config.file import ConfigError, Section, load_yaml
from p3dx_hil.config.robots import parse_shape
from p3dx_hil.config.run import RunConfig, parse_run_config

# how the next episode's starts are reached (FormationEnv's placements): embedded robots start afresh there;
# a simulator's robots are moved there (SIM_SET_POSE); a real robot is put there by the operator ("manual")
# or driven there, one robot at a time, through the run loop ("drive", `p3dx_hil.learning.placement`)
RESETS = ("auto", "manual", "drive")


@dataclass(frozen=True)
class LearnConfig:
    """A run config and how to learn on its robots."""

    run: RunConfig
    training: TrainingConfig
    arena: tuple[float, float, float, float] | None = None  # x_min, y_min, x_max, y_max (m)
    reset: str = "auto"
    # episodes in a row that may end on the safety distance before the session ends (their robots stopped for
    # good): one such episode is an ordinary outcome of learning, several in a row a setup or a policy to look at
    safety_stops: int = 3
    # the excitation shrinks as the weights settle (`controllers.experience.excitation_scale`): (settle, floor),
    # None keeps it whole
    excitation_schedule: tuple[float, float] | None = None
    # an episode whose separation error (true where a simulator says it) passes `error` m after `after_step`
    # ends there (the session goes on): exploring at a spacing the formation can pay near people
    spacing_bound: tuple[float, int] | None = None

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
    safety_stops = block.integer("safety_stops", LearnConfig.safety_stops, lo=1)
    schedule = bound = None
    if block.has("excitation_schedule"):
        s = block.section("excitation_schedule")
        schedule = (s.number("settle", lo=0.0, lo_open=True), s.number("floor", 0.25, lo=0.0, hi=1.0))
        s.done()
    if block.has("spacing_bound"):
        s = block.section("spacing_bound")
        bound = (s.number("error", lo=0.0, lo_open=True), s.integer("after_step", 0, lo=0))
        s.done()
    own = ("arena", "reset", "safety_stops", "excitation_schedule", "spacing_bound")
    values = {k: v for k, v in block.data.items() if k not in own}
    run = parse_run_config(data, source, controllers)
    shape = parse_shape(Section(data, source), run.safety_distance)  # checked already: the formation block's
    if shape is not None:  # a shape's robots learn on the shape's error system
        values.setdefault("scenario", shape.scenario.name)
        if values["scenario"] != shape.scenario.name:
            raise block.error("scenario", values["scenario"], f"{shape.scenario.name}, the formation's scenario "
                                                              "(or no scenario key)")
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
        if shape is not None and arena is not None:
            _check_arena(training, run, arena, block)
        check_rates(training)  # last: it trains on the model (some 50 ms)
    except TrainingConfigError as exc:
        raise ConfigError(source, f"learning.{exc.key}", exc.found, exc.allowed) from None
    return LearnConfig(run, training, None if arena is None else (arena[0], arena[1], arena[2], arena[3]), reset,
                       safety_stops, schedule, bound)


def _check_arena(training: TrainingConfig, run: RunConfig, arena: tuple[float, ...], block: Section) -> None:
    """A shape's robots fit the arena: their starts (and each episode's spread about them) and their places about
    the reference over an episode; else the first episode would end at the wall before anything is learned."""
    scenario = get_scenario(training.scenario)
    q0, _, _ = scenario.reference().at(np.arange(training.episode_steps + 1) * training.dt)
    places = (q0[:, None, :] + scenario.formation.offset_array[None]).reshape(-1, 2)
    starts = np.array([r.start_pose[:2] for r in run.robots])
    spread = training.start_spread
    lo = np.minimum(places.min(0), starts.min(0) - spread)
    hi = np.maximum(places.max(0), starts.max(0) + spread)
    if lo[0] < arena[0] or lo[1] < arena[1] or hi[0] > arena[2] or hi[1] > arena[3]:
        raise block.error("arena", list(arena), f"an arena holding the {scenario.name} formation's starts and its places "
                                                f"over an episode: x {lo[0]:.1f}..{hi[0]:.1f}, y {lo[1]:.1f}..{hi[1]:.1f} m")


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


def with_overrides(config: LearnConfig, steps: int | None) -> LearnConfig:
    """The config with `--steps` applied (each episode's ticks)."""
    if steps is None:
        return config
    if steps < 1:
        raise ConfigError("--steps", "", steps, "an integer >= 1")
    return replace(config, training=replace(config.training, steps=steps))
