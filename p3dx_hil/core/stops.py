"""Why a run stopped, as a typed value: what kind of stop, which robots, and the words the records show.

A `Stop` is the sentence the records and the user read (it is a `str`), with its `kind` and `robots` for the
code that must act on it: the supervisor makes them, the loop, the environment and the learner read them, and
nobody parses the words.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum


class StopKind(str, Enum):
    COMPLETED = "completed"  # every step done (an agent's peers end theirs with it)
    SAFETY_DISTANCE = "safety distance"  # two robots would come closer than the safety distance
    STALE_LINK = "stale link"  # no good SIP (a peer: no message) in time
    LINK_FAULT = "link fault"
    STALL = "stall"
    BATTERY = "battery low"
    IMPOSSIBLE_MOTION = "impossible motion"  # odometry that jumped farther than the clamp allows
    NON_FINITE = "non-finite command"
    PEER_STOPPED = "agent stopped"  # another laptop's agent stopped its robot
    ARENA = "arena"  # a robot left the learning arena
    SPACING = "spacing bound"  # a learning episode's separation error passed its bound
    OTHER = "other"  # a signal, an exception, a close: how the loop was left
    RESET = "reset"  # an episode of the environment ended by the next reset


class Stop(str):
    """A stop reason: the words (the `str` itself), its `kind`, the `robots` it names and the other robots' agents
    it says are `lost` (silent or gone without a stop: this agent's finding, or the one another agent said with its
    stop), which a team of learners must all know to keep the same episodes."""

    kind: StopKind
    robots: tuple[str, ...]
    lost: tuple[str, ...]

    def __new__(cls, text: str, kind: StopKind = StopKind.OTHER, robots: Sequence[str] = (),
                lost: Sequence[str] = ()) -> Stop:
        stop = super().__new__(cls, text)
        stop.kind, stop.robots, stop.lost = kind, tuple(robots), tuple(lost)
        return stop

    def __reduce__(self) -> tuple[type[Stop], tuple[str, StopKind, tuple[str, ...], tuple[str, ...]]]:
        return (Stop, (str(self), self.kind, self.robots, self.lost))


def lost_of(reason: str | None) -> tuple[str, ...]:
    """The robots whose agents a reason says are lost (none for a plain string)."""
    return reason.lost if isinstance(reason, Stop) else ()


def kind_of(reason: str | None) -> StopKind | None:
    """The kind of a reason (a plain string, one that did not come from the run core, is OTHER)."""
    if reason is None:
        return None
    return reason.kind if isinstance(reason, Stop) else StopKind.OTHER


# Ends after which the robots only stand (a learning session's next episode goes on with them): the team's
# completion, and an episode's end by the environment's bounds.
STANDING_ENDS = frozenset({StopKind.COMPLETED, StopKind.ARENA, StopKind.SPACING})
# Another agent's stop of these kinds is the team's: every agent ends its episode the same way (a learning
# session goes on); any other kind stops this agent's robots for good, as "agent stopped".
TEAM_STOPS = frozenset({StopKind.SAFETY_DISTANCE, StopKind.ARENA, StopKind.SPACING})

COMPLETED = Stop("completed", StopKind.COMPLETED)
RESET = Stop("reset", StopKind.RESET)
# the words of a safety-distance stop, as the records keep them (episodes.csv reads them back as plain text)
SAFETY_DISTANCE = "would come closer than the safety distance"
