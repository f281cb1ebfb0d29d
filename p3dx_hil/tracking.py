"""One robot's receive side in the application: the filter over its SIPs, and what the checks need of them.

The run loop and `replay` feed the same `RobotTracker` the same samples, so what a replay says the run
saw is what the run saw: one path from a decoded SIP to the filtered state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.latency import DeadTimeEstimator
from drivers.odometry import FilteredState, FilterNoise, OdometryFilter
from drivers.robot import Sample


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
    def of(cls, name: str, noise: FilterNoise, dead_time: DeadTimeEstimator | None = None) -> "RobotTracker":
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
