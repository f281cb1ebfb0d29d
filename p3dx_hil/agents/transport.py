"""Agents on several laptops: the message each robot's agent publishes every tick, and the transports.

An agent publishes its robot's filtered state, the local error `e_i` and action `u_i` of its step, and,
once it has stopped, why; it reads the latest message of every other robot, and hears when another agent's
transport closed (`Received.gone`): a process killed on its laptop closes its sockets, which its peers see at
once, long before its silence would reach `agents.peer_timeout`. `InProcessBus` serves agents
in one process (one laptop, the tests); `ZenohTransport` serves several laptops (eclipse-zenoh in peer
mode, explicit endpoints, no multicast scouting, so agents only ever talk to the machines the config names).
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol

from drivers.clock import Clock
from drivers.errors import LinkError
from drivers.health import RATE_WINDOW_S, RateMeter
from p3dx_hil.core.stops import Stop, StopKind, kind_of, lost_of

log = logging.getLogger(__name__)


class TransportError(LinkError):
    """A transport could not be opened, or a message could not be read."""


@dataclass(frozen=True)
class AgentMessage:
    """One robot's tick, as its agent tells the others (world frame, SI units)."""

    robot: str
    seq: int
    t: float  # the agent's run time of the tick, s
    state: tuple[float, float, float, float, float]  # filtered x, y, theta, v, omega
    command: tuple[float, float] = (0.0, 0.0)  # v, omega sent to the robot this tick
    error: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # e_i of eq. 3
    action: tuple[float, float] = (0.0, 0.0)  # the policy's u_i
    policy: str = ""  # fingerprint of the shared policy the agent runs
    enabled: bool = False  # the robot reports its motors enabled
    stop: str | None = None  # set once the agent has stopped its robot: the others stop too (a `Stop`, its kind on the wire)
    ahead: float = 0.0  # s: `planned` is the robot's pose this long after `t`, when this tick's command acts
    planned: tuple[float, float, float] | None = None  # predicted x, y, theta (None: an older agent's, use state)
    truth: tuple[float, float, float] | None = None  # a simulator's true pose of the robot (x, y, theta)
    episode: int = 0  # a learning session's episode (0: a run); an agent hears only its own episode's messages
    weights: tuple[float, ...] | None = None  # a learning agent's [critic | actor] after the team's update of ...
    updated: int = 0  # ... this tick (of its seq; 0: none yet), the last one every agent had said when it sent
    clamped: bool = False  # the clamp cut this tick's command (the robot does not move as the policy asked)
    cost: float | None = None  # a learning agent's stop message: its robot's cost over the episode (sum r_i dt)
    reference_acceleration: tuple[float, float] | None = None  # a learning agent's a0 at its robot's time of the tick

    def encode(self) -> bytes:
        fields = asdict(self)
        if self.stop is not None:  # its kind, for the other agents to act on (the words are for people), and the
            fields["stop_kind"] = kind_of(self.stop).value  # type: ignore[union-attr]
            fields["lost"] = list(lost_of(self.stop))  # robots whose agents it lost (silent, gone): `Stop.lost`
        return json.dumps(fields, separators=(",", ":")).encode()

    @classmethod
    def decode(cls, data: bytes) -> AgentMessage:
        """The message in `data`; a `TransportError` naming what is wrong otherwise."""
        try:
            raw = json.loads(data)
        except (UnicodeDecodeError, ValueError) as exc:
            raise TransportError(f"agent message is not JSON ({exc})") from None
        required = {"robot", "seq", "t", "state"}  # keys beyond the known ones are a newer agent's: ignored
        if not isinstance(raw, dict) or not required <= set(raw):
            raise TransportError(f"agent message has keys {sorted(raw) if isinstance(raw, dict) else raw!r}, "
                                 f"needs at least {sorted(required)}")
        try:
            message = cls(
                robot=str(raw["robot"]), seq=int(raw["seq"]), t=float(raw["t"]),
                state=_floats(raw["state"], 5), command=_floats(raw.get("command", (0, 0)), 2),
                error=_floats(raw.get("error", (0, 0, 0, 0)), 4), action=_floats(raw.get("action", (0, 0)), 2),
                policy=str(raw.get("policy", "")), enabled=bool(raw.get("enabled", False)),
                stop=_stop(raw),
                ahead=float(raw.get("ahead", 0.0)),
                planned=None if raw.get("planned") is None else _floats(raw["planned"], 3),
                truth=None if raw.get("truth") is None else _floats(raw["truth"], 3),
                episode=int(raw.get("episode", 0)), clamped=bool(raw.get("clamped", False)),
                updated=int(raw.get("updated", 0)), cost=None if raw.get("cost") is None else float(raw["cost"]),
                reference_acceleration=(None if raw.get("reference_acceleration") is None
                                        else _floats(raw["reference_acceleration"], 2)),
                weights=None if raw.get("weights") is None else _floats(raw["weights"], len(raw["weights"])),
            )
        except (TypeError, ValueError) as exc:
            raise TransportError(f"agent message from {raw.get('robot')!r}: {exc}") from None
        if not all(math.isfinite(v) for v in (*message.state, *(message.planned or ()), message.ahead)):
            raise TransportError(f"agent message from {message.robot!r}: non-finite state {message.state}")
        if not all(math.isfinite(w) for w in message.weights or ()):
            raise TransportError(f"agent message from {message.robot!r}: non-finite weights")
        return message


def _stop(raw: dict[str, Any]) -> Stop | None:
    """A stop message's reason with its kind (an older agent's says none, a newer one's may be unknown: OTHER)
    and the agents it lost."""
    if raw.get("stop") is None:
        return None
    try:
        kind = StopKind(raw.get("stop_kind", StopKind.OTHER.value))
    except ValueError:
        kind = StopKind.OTHER
    return Stop(str(raw["stop"]), kind, lost=_names(raw.get("lost", ())))


def _names(value: Any) -> tuple[str, ...]:
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ValueError(f"expected a list of robot names, found {value!r}")
    return tuple(value)


def _floats(value: Any, n: int) -> Any:
    if not isinstance(value, (list, tuple)) or len(value) != n or not n:
        raise ValueError(f"expected {n} numbers, found {value!r}")
    return tuple(float(v) for v in value)




@dataclass(frozen=True)
class Received:
    """The latest message of one robot, with the receiving clock's time of arrival, a count and a rate."""

    message: AgentMessage
    at: float
    count: int
    rate_hz: float = 0.0  # messages per second over the last RATE_WINDOW_S
    gone: bool = False  # the robot's agent has left since: its transport closed (a killed process's sockets too)


class Transport(Protocol):
    """What the run loop needs to hear the other robots' agents and to be heard."""

    def publish(self, message: AgentMessage) -> None: ...

    def latest(self) -> dict[str, Received]: ...  # every robot heard from, except this agent's own

    def recent(self, robot: str) -> list[AgentMessage]: ...  # its last RECENT messages, oldest first

    def close(self) -> None: ...


ALIVE = "alive"  # the key chunk under the prefix of the agents' liveliness tokens (PREFIX/alive/ROBOT)
RECENT = 16  # messages kept per robot beside its latest: a reader a few ticks late still sees each one


class _Inbox:
    """Latest message per robot and its last few, kept under a lock (a transport's callback thread writes it)."""

    def __init__(self, clock: Clock, own: Sequence[str]) -> None:
        self.clock, self.own = clock, set(own)
        self._latest: dict[str, Received] = {}
        self._recent: dict[str, deque[AgentMessage]] = {}
        self._arrivals: dict[str, RateMeter] = {}
        self._lock = threading.Lock()
        self.bad_messages = 0

    def deliver(self, message: AgentMessage) -> None:
        if message.robot in self.own:
            return
        now = self.clock.now()
        with self._lock:
            before = self._latest.get(message.robot)
            if before is not None and (message.episode, message.seq) < (before.message.episode, before.message.seq):
                return  # late and out of order: the newer state stands (a new episode counts from 0 again)
            meter = self._arrivals.setdefault(message.robot, RateMeter(RATE_WINDOW_S, min_span=RATE_WINDOW_S / 2))
            meter.add(now)
            self._latest[message.robot] = Received(message, now, 1 + (before.count if before else 0), meter.rate)
            self._recent.setdefault(message.robot, deque(maxlen=RECENT)).append(message)

    def depart(self, robot: str) -> None:
        """`robot`'s agent has left (its transport closed): its latest message is its last. A robot not heard yet
        has nothing to mark (the start barrier waits for it as before)."""
        with self._lock:
            before = self._latest.get(robot)
            if before is not None and robot not in self.own:
                self._latest[robot] = replace(before, gone=True)

    def deliver_bytes(self, data: bytes) -> None:
        try:
            self.deliver(AgentMessage.decode(data))
        except TransportError as exc:  # a bad message is counted and dropped, never raised in a callback
            self.bad_messages += 1
            log.warning("dropped an agent message: %s", exc)

    def latest(self) -> dict[str, Received]:
        with self._lock:
            return dict(self._latest)

    def recent(self, robot: str) -> list[AgentMessage]:
        with self._lock:
            return list(self._recent.get(robot, ()))


class InProcessBus:
    """Agents in one process: `bus.transport(["r0"])` for each; a message reaches the others at once."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._inboxes: list[_Inbox] = []

    def transport(self, own: Sequence[str]) -> InProcessTransport:
        inbox = _Inbox(self.clock, own)
        self._inboxes.append(inbox)
        return InProcessTransport(self, inbox)

    def _depart(self, leaving: _Inbox) -> None:
        """A transport closed: the others hear that its robots' agents left, as a Zenoh session's peers do."""
        for inbox in list(self._inboxes):
            for robot in leaving.own:
                inbox.depart(robot)

    def _publish(self, message: AgentMessage) -> None:
        data = message.encode()  # through the codec, as on the wire
        for inbox in list(self._inboxes):
            inbox.deliver_bytes(data)


class InProcessTransport:
    def __init__(self, bus: InProcessBus, inbox: _Inbox) -> None:
        self.bus, self._inbox, self.closed = bus, inbox, False

    def publish(self, message: AgentMessage) -> None:
        if not self.closed:
            self.bus._publish(message)

    def latest(self) -> dict[str, Received]:
        return self._inbox.latest()

    def recent(self, robot: str) -> list[AgentMessage]:
        return self._inbox.recent(robot)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.bus._depart(self._inbox)


class ZenohTransport:
    """One agent on a Zenoh session: publishes on `PREFIX/ROBOT`, subscribes to `PREFIX/*`.

    Peer mode, listening on `listen` and connecting to `connect` (Zenoh endpoints such as
    `tcp/192.168.1.12:7447`), multicast and gossip scouting off: no traffic to machines not named. Each agent
    holds a liveliness token `PREFIX/alive/ROBOT`, which Zenoh withdraws when its session ends, however it ends:
    a peer whose token goes is marked gone (`Received.gone`).
    """

    def __init__(self, own: str, clock: Clock, *, prefix: str, listen: Sequence[str], connect: Sequence[str]) -> None:
        try:
            import zenoh
        except ImportError:
            raise TransportError("the Zenoh transport needs eclipse-zenoh: pip install 'p3dx-hil[zenoh]'") from None
        config = zenoh.Config()
        for key, value in (("mode", "peer"), ("listen/endpoints", list(listen)), ("connect/endpoints", list(connect)),
                           ("scouting/multicast/enabled", False), ("scouting/gossip/enabled", False)):
            config.insert_json5(key, json.dumps(value))
        self.own, self.key = own, f"{prefix}/{own}"
        self._inbox = _Inbox(clock, [own])
        try:
            self._session = zenoh.open(config)
        except Exception as exc:  # zenoh raises its own error type for a bad endpoint
            raise TransportError(f"cannot open a Zenoh session listening on {list(listen)}: {exc}") from None
        self._publisher = self._session.declare_publisher(self.key)
        self._subscriber = self._session.declare_subscriber(
            f"{prefix}/*", lambda sample: self._inbox.deliver_bytes(sample.payload.to_bytes())
        )
        liveliness = self._session.liveliness()
        self._token = liveliness.declare_token(f"{prefix}/{ALIVE}/{own}")
        self._alive = liveliness.declare_subscriber(f"{prefix}/{ALIVE}/*", self._on_liveliness, history=True)
        self.closed = False

    def _on_liveliness(self, sample: Any) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.DELETE:  # an agent's session ended: closed, or its process killed
            self._inbox.depart(str(sample.key_expr).rsplit("/", 1)[-1])

    @property
    def bad_messages(self) -> int:
        return self._inbox.bad_messages

    def publish(self, message: AgentMessage) -> None:
        if not self.closed:
            self._publisher.put(message.encode())

    def latest(self) -> dict[str, Received]:
        return self._inbox.latest()

    def recent(self, robot: str) -> list[AgentMessage]:
        return self._inbox.recent(robot)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for thing in (self._alive, self._token, self._subscriber, self._publisher):
            try:
                thing.undeclare()
            except Exception:  # closing must not raise
                pass
        self._session.close()
