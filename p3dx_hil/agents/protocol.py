"""The agent protocol: what one laptop's loop says to the other laptops' agents, and when.

Over a `Transport` (`p3dx_hil.agents.transport`): at the start, each agent says where its robots are until every
other robot's agent has said so too; each tick it publishes its robots' states, `e_i`, `u_i` and plans and
hears the others' (`Peer.heard`); once, when it stops, it says why (the others stop theirs). The first
agent through its steps says COMPLETED, which ends the run for all.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.deployment import Plan
from drivers.clock import Clock
from drivers.errors import LinkFault
from p3dx_hil.agents.transport import AgentMessage, Transport
from p3dx_hil.core.stops import COMPLETED
from p3dx_hil.core.team import LocalRobot, Peer, RobotState


@dataclass(frozen=True)
class Part:
    """This process's part of the team, what a run, an environment or a learning session is told once: the robots
    it drives (None: every robot of the config) and the transport to the other robots' agents (None: there are
    none, it drives them all)."""

    robots: tuple[str, ...] | None = None
    peers: Transport | None = None

    @classmethod
    def agent(cls, robot: str, peers: Transport) -> Part:
        """One laptop's agent: its own robot, the others heard over `peers`."""
        return cls((robot,), peers)

    def local(self, names: Sequence[str]) -> list[str]:
        """Of the config's robot `names`, those this process drives, in the config's order."""
        return [n for n in names if self.robots is None or n in self.robots]


WHOLE = Part()  # one process drives every robot


@dataclass(frozen=True)
class LearnerSays:
    """What a learning agent adds to its robot's message of a tick: its row of the team's weights, the tick whose
    team update they include, and its actor's own action (the message's `action`, in place of the policy's)."""

    weights: tuple[float, ...]
    updated: int
    action: tuple[float, float]
    reference_acceleration: tuple[float, float] = (0.0, 0.0)  # a0 at its robot's time: the update's p_rate term


def _row_or_zeros(values: Any, n: int) -> tuple[float, ...]:
    """`n` floats of `values` (an array row) as the message's tuple; zeros when there are none."""
    return tuple(float(c) for c in values) if values is not None else (0.0,) * n


class AgentProtocol:
    """One agent's side of the team's conversation: its peers, its messages, its stop announcement."""

    alone = False  # other agents hear this one: its robots' ports close only once they are told of a stop

    def __init__(self, transport: Transport, peers: Sequence[str], policy: str, timeout: float, episode: int = 0) -> None:
        """`episode`: of a learning session (0: a run); the messages of another episode are not heard."""
        self.transport, self.policy, self.episode = transport, policy, episode
        self.peers = [Peer(name, policy, timeout) for name in peers]
        self.announced = False
        self.cost: float | None = None  # a learning agent's episode cost, said with its stop

    def hear(self) -> None:
        """Every peer's latest message of this episode, as of now."""
        heard = self.transport.latest()
        for peer in self.peers:
            latest = heard.get(peer.name)
            if latest is not None and latest.message.episode == self.episode:
                peer.heard = latest

    def completed(self) -> bool:
        """Another agent has done all its steps: the team's run is over."""
        return any(p.heard is not None and p.message.stop == COMPLETED for p in self.peers)

    def wait_for_peers(self, robots: Sequence[LocalRobot], read: Callable[[], None], clock: Clock, period: float,
                       timeout: float) -> None:
        """Say where our robots are (`read` takes their SIPs), at the run's rate, until every other robot's agent
        has said so too."""
        end = clock.now() + timeout
        while True:
            read()
            now = clock.now()
            for r in robots:
                self.publish(r, 0, 0.0, r.view(now))
            self.hear()
            missing = [p.name for p in self.peers if p.heard is None]
            if not missing:
                return
            if now >= end:
                raise LinkFault(f"no agent of {', '.join(missing)} heard within {timeout:g} s")
            clock.sleep(period)

    def publish(self, robot: LocalRobot, seq: int, t: float, state: RobotState, error: Any = None, action: Any = None,
                stop: str | None = None, plan: Plan | None = None, now: float = 0.0, **shared: Any) -> None:
        """`plan`: where the robot will be when this tick's command acts (its new velocity is `command`);
        `shared`: what a learning agent adds (its `weights`). A stop's message says which agents it lost (a `Stop`'s)."""
        sample = robot.driver.latest
        self.transport.publish(AgentMessage(
            robot=robot.name, seq=seq, t=t, state=state.wire(),
            command=(robot.v_cmd, robot.omega_cmd) if not stop else (0.0, 0.0),
            error=_row_or_zeros(error, 4), action=_row_or_zeros(action, 2),  # type: ignore[arg-type]
            policy=self.policy, enabled=bool(sample and sample.sip.motors_enabled), stop=stop,
            ahead=plan.at - now if plan is not None else 0.0, planned=plan.pose if plan is not None else None,
            truth=robot.truth, episode=self.episode, clamped=robot.clamped, **shared,
        ))

    def tell(self, robots: Sequence[tuple[int, LocalRobot]], step: int, t: float, plans: Sequence[Plan], errors: Any,
             actions: Any, reason: str | None, now: float, share: Mapping[str, LearnerSays] | None = None) -> None:
        """Every local robot's message of the tick (by its row of the team) to the other agents (a stop's, if
        `reason`); `share`: what a learning agent adds to its robot's message, by name."""
        for i, robot in robots:
            said = (share or {}).get(robot.name)
            if said is None:
                self.publish(robot, step, t, robot.state, _row(errors, i), _row(actions, i), reason, plans[i], now)
            else:
                self.publish(robot, step, t, robot.state, _row(errors, i), said.action, reason, plans[i], now,
                             weights=said.weights, updated=said.updated,
                             reference_acceleration=said.reference_acceleration)

    def announce_stop(self, robots: Sequence[LocalRobot], seq: int, t: float, now: float, why: str) -> None:
        """Tell the other agents, once, that this one has stopped its robots (they stop theirs)."""
        if self.announced:
            return
        self.announced = True
        for robot in robots:
            if robot.started:
                try:
                    self.publish(robot, seq, t, robot.view(now), stop=why, cost=self.cost)
                except Exception:  # the robots are stopped already; a dead transport must not mask why
                    pass


class Alone(AgentProtocol):
    """The protocol of a process that drives every robot itself: no one to hear or to tell."""

    alone = True

    def __init__(self) -> None:
        super().__init__(_NoTransport(), (), "", 0.0)

    def hear(self) -> None:
        pass

    def completed(self) -> bool:
        return False

    def wait_for_peers(self, robots: Sequence[LocalRobot], read: Callable[[], None], clock: Clock, period: float,
                       timeout: float) -> None:
        pass

    def publish(self, *args: Any, **kwargs: Any) -> None:
        pass

    def tell(self, *args: Any, **kwargs: Any) -> None:
        pass

    def announce_stop(self, *args: Any, **kwargs: Any) -> None:
        pass


class _NoTransport:
    def publish(self, message: AgentMessage) -> None:
        pass

    def latest(self) -> dict[str, Any]:
        return {}

    def recent(self, robot: str) -> list[AgentMessage]:
        return []

    def close(self) -> None:
        pass


def _row(values: Any, i: int) -> Any:
    """Robot i's row of a per-robot array of the control step (None: the controller has none)."""
    return None if values is None else np.asarray(values)[i]
