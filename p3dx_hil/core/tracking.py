"""One robot's receive side in the application: the filter over its SIPs, and what the checks need of them.

The run loop and `replay` feed the same `RobotTracker` the same samples, so what a replay says the run
saw is what the run saw: one path from a decoded SIP to the filtered state.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from controllers.latency import DeadTimeEstimator
from drivers.robot import Sample
from p3dx_hil.core.estimation import FilteredState, FilterNoise, OdometryFilter

TICK_SLACK_S = 1e-9  # a SIP read at a tick's own time belongs to that tick (float sums of dt differ by ~1e-15)


@dataclass
class RobotTracker:
    """The filter of one robot, the last SIP it took, and how far and fast odometry went between the last two.

    `update` takes the driver's latest sample and does nothing unless it is a new SIP (a new sequence
    number); `dead_time`, if given, is fed every new SIP's measured velocity.
    """

    name: str
    filter: OdometryFilter
    dead_time: DeadTimeEstimator | None = None
    seq: int = -1
    state: FilteredState | None = None
    last: Sample | None = None  # the latest SIP taken
    moved: tuple[float, float] = (0.0, 0.0)  # (m, s) between the last two SIPs: the supervisor's impossible-motion check

    @classmethod
    def of(cls, name: str, noise: FilterNoise, dead_time: DeadTimeEstimator | None = None) -> RobotTracker:
        return cls(name, OdometryFilter(noise), dead_time)

    def update(self, sample: Sample | None) -> FilteredState | None:
        """The filtered state after `sample` if it is a new SIP, else None (nothing changes)."""
        if sample is None or sample.seq == self.seq:
            return None
        self.seq = sample.seq
        if self.last is not None:
            a, b = self.last.odometry, sample.odometry
            self.moved = (math.hypot(b.x - a.x, b.y - a.y), sample.received_at - self.last.received_at)
        self.last = sample
        self.state = self.filter.update(sample.odometry, sample.received_at)
        if self.dead_time is not None:
            self.dead_time.add_measurement(sample.received_at, sample.odometry.v, sample.odometry.omega)
        return self.state


def replay_filter(sips: Sequence[Sample], noise: FilterNoise, ticks: Sequence[float] | None = None,
                  first_read: float | None = None) -> list[tuple[float, FilteredState]]:
    """The filtered state the run saw, through the run's own `RobotTracker`: at each of `ticks` (capture
    times), the latest new SIP, then a prediction to the tick, as the loop reads and predicts. Before the
    first tick, the latest SIP at `first_read` (when the run's filters started) and every SIP after it.
    Without ticks: one update per SIP, at its time."""
    tracker = RobotTracker.of("replay", noise)
    out: list[tuple[float, FilteredState]] = []
    if not ticks:
        for s in sips:
            if (state := tracker.update(s)) is not None:
                out.append((s.received_at, state))
        return out
    i = 0
    start = ticks[0] if first_read is None else first_read
    while i < len(sips) and sips[i].received_at <= start + TICK_SLACK_S:
        i += 1
    if first_read is not None and i:
        tracker.update(sips[i - 1])
    for k, tick in enumerate(ticks):
        limit = tick + TICK_SLACK_S
        if k == 0 and first_read is not None:  # the wait for first SIPs: each SIP as it came
            while i < len(sips) and sips[i].received_at <= limit:
                tracker.update(sips[i])
                i += 1
        while i < len(sips) and sips[i].received_at <= limit:
            i += 1
        if i:
            tracker.update(sips[i - 1])  # nothing unless it is a SIP the tracker has not taken
        if tracker.state is not None:
            out.append((tick, tracker.filter.predict(tick)))
    return out
