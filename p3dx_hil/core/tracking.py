"""One robot's receive side in the application: the filter over its SIPs, and what the checks need of them.

The run loop and `replay` feed the same `RobotTracker` the same samples, so what a replay says the run
saw is what the run saw: one path from a decoded SIP to the filtered state. A prediction carries the
filter to its instant (a later SIP is taken from there), so the estimate depends on every instant the loop
looked at the robot, not only on its SIPs: the tracker keeps each step (`FilterStep`), the run records them
with each tick (`<robot>.filter_steps`) and `replay_steps` redoes them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

from controllers.latency import DeadTimeEstimator
from drivers.errors import InputError
from drivers.robot import Sample
from p3dx_hil.core.estimation import FilteredState, FilterNoise, OdometryFilter

TICK_SLACK_S = 1e-9  # a SIP read at a tick's own time belongs to that tick (float sums of dt differ by ~1e-15)


@dataclass(frozen=True)
class FilterStep:
    """One step of a robot's filter: it took the SIP numbered `seq`, stamped `at` by the driver, or (`seq`
    None) it was predicted to the instant `at`; clock seconds (monotonic; --fast: simulated)."""

    at: float
    seq: int | None = None

    def text(self) -> str:
        """`SEQ@STAMP` or `INSTANT`, each float as repr writes it (it reads back to the same float)."""
        return repr(self.at) if self.seq is None else f"{self.seq}@{self.at!r}"


def steps_text(steps: Sequence[FilterStep]) -> str:
    return " ".join(s.text() for s in steps)


def parse_steps(text: str, where: str) -> list[FilterStep]:
    """The steps of `steps_text`; a bad token is one InputError naming `where`."""
    steps = []
    for token in text.split():
        seq, _, at = token.rpartition("@")
        try:
            step = FilterStep(float(at), int(seq) if seq else None)
        except ValueError:
            step = None
        if step is None or not math.isfinite(step.at):
            raise InputError(f"{where}: found {token!r}, expected a SIP taken (SEQ@STAMP) or an instant (s)")
        steps.append(step)
    return steps


@dataclass
class RobotTracker:
    """The filter of one robot, the last SIP it took, and how far and fast odometry went between the last two.

    `update` takes the driver's latest sample and does nothing unless it is a new SIP (a new sequence
    number); `dead_time`, if given, is fed every new SIP's measured velocity. `predict` carries the filter
    to an instant. Each step that changes the filter is kept until `take_steps`.
    """

    name: str
    filter: OdometryFilter
    dead_time: DeadTimeEstimator | None = None
    seq: int = -1
    state: FilteredState | None = None
    last: Sample | None = None  # the latest SIP taken
    moved: tuple[float, float] = (0.0, 0.0)  # (m, s) between the last two SIPs: the supervisor's impossible-motion check
    steps: list[FilterStep] = field(default_factory=list)  # since the last `take_steps`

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
        self.steps.append(FilterStep(sample.received_at, sample.seq))
        self.state = self.filter.update(sample.odometry, sample.received_at)
        if self.dead_time is not None:
            self.dead_time.add_measurement(sample.received_at, sample.odometry.v, sample.odometry.omega)
        return self.state

    def predict(self, t: float) -> FilteredState:
        """The estimate at `t`, the filter carried there (a step, unless it is there or past it already)."""
        at = self.filter.time
        if at is not None and t > at:
            self.steps.append(FilterStep(t))
        return self.filter.predict(t)

    def take_steps(self) -> str:
        """The steps since the last call, as text (`steps_text`); they are forgotten."""
        text, self.steps = steps_text(self.steps), []
        return text


def replay_steps(tracker: RobotTracker, steps: Sequence[FilterStep], sips: Mapping[int, Sample],
                 where: str) -> FilteredState | None:
    """`steps` redone on `tracker`: each SIP taken (the decoded one of that number, with the run's stamp) and
    each prediction, in order; the estimate after the last step (None: no SIP yet). A SIP the decoded ones
    lack is one InputError naming `where`."""
    state = tracker.state
    for step in steps:
        if step.seq is None:
            state = tracker.predict(step.at)
            continue
        sample = sips.get(step.seq)
        if sample is None:
            raise InputError(f"{where}: SIP {step.seq} is not in the capture")
        state = tracker.update(replace(sample, received_at=step.at)) or state
    return state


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
