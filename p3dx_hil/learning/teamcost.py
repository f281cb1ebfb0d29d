"""One laptop's agent after its episode: what the other agents said of it, and the team's cost of it, the same number
on every laptop (`FormationEnv.last_said`, `FormationEnv.team_cost`)."""

from __future__ import annotations

from collections.abc import Sequence

from controllers.experience import Heard
from drivers.clock import Clock
from p3dx_hil.agents.transport import AgentMessage, Transport
from p3dx_hil.learning.observation import heard_of


def last_said(peers: Transport, team: Sequence[str], local: Sequence[str], episode: int, clock: Clock,
              timeout: float) -> dict[str, list[Heard]]:
    """Each other robot's messages of `episode` (as `info["neighbours"]`), once its last one (its stop, with its
    cost) has come or `timeout` s of `clock` have passed."""
    end = clock.now() + timeout
    while True:
        said = {n: _of_episode(peers, n, episode) for n in team if n not in local}
        # each one's last: its stop, said with its cost when the run's close announces it
        if all(s and s[-1].stop is not None and s[-1].cost is not None for s in said.values()) or clock.now() >= end:
            return {n: [heard_of(m) for m in s if m.stop is None] for n, s in said.items()}  # a stop says no tick
        clock.sleep(0.01)


def team_cost(peers: Transport, team: Sequence[str], local: Sequence[str], episode: int, own: float) -> float | None:
    """The team's cost of `episode`: this process's agents' (`own`, the sum of their r_i dt) and each other agent's
    as its stop message said, summed in the team's order, so that every agent reports the same number; None if an
    agent's was not heard."""
    costs: list[float] = []
    for name in team:
        if name in local:
            if name == local[0]:  # this process's agents, together
                costs.append(own)
            continue
        last = [m for m in _of_episode(peers, name, episode) if m.stop is not None]
        if not last or last[-1].cost is None:
            return None
        costs.append(last[-1].cost)
    return float(sum(costs))


def _of_episode(peers: Transport, name: str, episode: int) -> list[AgentMessage]:
    return [m for m in peers.recent(name) if m.episode == episode]
