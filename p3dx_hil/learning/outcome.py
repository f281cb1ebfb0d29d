"""What a `FormationEnv` step gives back besides the loop's tick: each agent's observation, its reward's cost and its
info, and whether the tick just recorded ends the episode (the arena, the spacing bound).

- Observation of agent i, `4 + 5 (N - 1)` floats, what the paper lets robot i see: its own local error
  `(e_qx, e_qy, e_px, e_py)` (eq. 3, of the controlled points, as the deployed controller forms it: m, m, m/s, m/s,
  in the world frame), then for every other robot j in the config's order `(a_ij, e_j)`: 1 and j's local error if j
  is its neighbour on the range graph now, else five zeros (`p3dx_hil.learning.observation`).
- Cost of agent i (its reward is minus it): eq. 5, `r_i = q |e_i|^2 + R_ii |u_i|^2 + R_ij sum_j a_ij |u_j|^2` on the
  tick acted on, a peer's error and action as its agent said them.
- Info per agent: the separation error, its link state and dead time, whether the clamp cut its last command
  (`clamped`), on a simulator its true pose, and what a learner's model needs: `pinning` (b_i: 1 if the robot sees
  the reference), `reference_acceleration` (a0 at the robot's time, m/s^2) and `graph` (the range graph a_ij as this
  process forms it from every robot's state, for the consensus weights); on one laptop of several, `neighbours`.
- A tick ends the episode (the robots stand; the session goes on) when a robot's filtered position leaves the
  `arena`, or when the separation error (the true one where a simulator gives it) passes the spacing bound.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from controllers.learning import CostWeights, GraphCache, stage_cost
from p3dx_hil.agents.transport import Transport
from p3dx_hil.core.loop import Experiment, Sensed
from p3dx_hil.core.snapshot import TickSnapshot
from p3dx_hil.core.stops import Stop, StopKind
from p3dx_hil.core.team import Peer
from p3dx_hil.learning.observation import heard_of, observations


class StepOutcomes:
    """An env's agents' observations, costs and infos of a tick, and its own ends of an episode, for one team:
    `team` the config's robots (the controller's rows), `agents` this process's of them at `rows`, `peers` the
    other laptops' agents' messages (None: this process has every robot)."""

    def __init__(self, team: Sequence[str], agents: Sequence[str], rows: Sequence[int], cost: CostWeights,
                 peers: Transport | None, arena: tuple[float, float, float, float] | None,
                 spacing_bound: tuple[float, int] | None) -> None:
        self.team, self.agents, self.rows, self.peers = list(team), list(agents), list(rows), peers
        self.arena, self.spacing_bound = arena, spacing_bound
        self.graph = GraphCache(cost=cost)  # the terms of the graph a cost was last computed on

    def team_errors(self, experiment: Experiment | None, sensed: Sensed) -> np.ndarray:
        """(N, 4): our robots' local errors as the controller formed them, a peer's as its agent said."""
        control = sensed.control
        errors = np.zeros((len(self.team), 4)) if control.errors is None else np.array(control.errors, dtype=float)
        for j, peer in heard_peers(experiment):
            errors[j] = peer.message.error
        return errors

    def costs(self, experiment: Experiment | None, sensed: Sensed, u: np.ndarray) -> np.ndarray:
        """`r_i` of eq. 5 for every robot on the tick acted on (its errors and graph, the given actions `u`)."""
        control, n = sensed.control, len(u)
        adjacency = np.ones((n, n)) - np.eye(n) if control.adjacency is None else np.asarray(control.adjacency, float)
        pinning = np.zeros(n) if control.pinning is None else control.pinning
        terms = self.graph(adjacency, pinning)
        actions = u.copy()
        for j, peer in heard_peers(experiment):  # a peer's u_j as its agent said
            actions[j] = peer.message.action
        return stage_cost(self.team_errors(experiment, sensed), actions, terms)

    def observe(self, experiment: Experiment | None, seen: Sensed) -> dict[str, np.ndarray]:
        """Each agent's observation of the tick `seen`."""
        rows = observations(self.team_errors(experiment, seen), seen.control.adjacency)
        return {a: rows[i] for a, i in zip(self.agents, self.rows, strict=True)}

    def infos(self, experiment: Experiment | None, seen: Sensed | None, sensed: Sensed | None,
              episode: int) -> dict[str, dict[str, Any]]:
        """Each agent's info: of the last tick recorded, of the tick `seen` (its graph, pinning, a0) and, while the
        episode goes on, of the tick about to be acted on (`sensed`: where its robot is)."""
        tick = experiment.last_tick if experiment is not None else None
        control = seen.control if seen is not None else None
        neighbours = {p.name: [heard_of(m) for m in self.peers.recent(p.name) if m.episode == episode and m.stop is None]
                      for _, p in heard_peers(experiment)} if self.peers is not None else {}
        infos: dict[str, dict[str, Any]] = {}
        for name, i in zip(self.agents, self.rows, strict=True):
            info: dict[str, Any] = {"episode_index": episode}  # not "episode": Monitor's statistics' key
            if experiment is not None:
                info["clamped"] = experiment.team[i].clamped  # the clamp cut its last command
            if sensed is not None:  # where its robot is, as the tick about to be acted on sensed it
                r = sensed.robots[i]
                info["pose"] = (r.x, r.y, r.theta)
            if neighbours:
                info["neighbours"] = neighbours
            if control is not None and control.pinning is not None and control.accelerations is not None:
                info.update(pinning=float(control.pinning[i]), reference_acceleration=control.accelerations[i].copy(),
                            graph=None if control.adjacency is None else np.array(control.adjacency))
            if tick is not None:
                r = tick.robots[i]
                info.update(separation_error=tick.separation_error, link=str(r.link), dead_time=r.dead_time)
                if not math.isnan(r.true_x):
                    info["true_pose"] = (r.true_x, r.true_y, r.true_theta)
            infos[name] = info
        return infos

    def out_of_bounds(self, tick: TickSnapshot | None) -> Stop | None:
        """Why the tick just recorded ends the episode: a robot out of the arena, or the separation error past the
        spacing bound; None: it does not."""
        if tick is None:
            return None
        if self.arena is not None:
            x0, y0, x1, y1 = self.arena
            for r in tick.robots:
                if not (x0 <= r.x <= x1 and y0 <= r.y <= y1):
                    return Stop(f"{r.name} left the arena at ({r.x:.2f}, {r.y:.2f}) m", StopKind.ARENA, [r.name])
        if self.spacing_bound is not None:
            bound, after = self.spacing_bound
            error = tick.true_separation_error if math.isfinite(tick.true_separation_error) else tick.separation_error
            if tick.step > after and error > bound:
                return Stop(f"separation error {error * 100:.1f} cm past the spacing bound {bound * 100:g} cm at step "
                            f"{tick.step}", StopKind.SPACING, [r.name for r in tick.robots])
        return None


def heard_peers(experiment: Experiment | None) -> list[tuple[int, Peer]]:
    """The episode's peers heard from so far, each with its row in the team."""
    if experiment is None:
        return []
    return [(experiment.team.index(p), p) for p in experiment.agents.peers if p.heard is not None]
