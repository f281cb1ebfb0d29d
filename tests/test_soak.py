"""Memory flat over a long run: what the run loop, the recorder, the statistics, the telemetry and the
drivers keep per tick is on disk, a running sum or a window of fixed length. Measured with tracemalloc
(RSS is too noisy for a test): what is held at one tick against what is held 800 ticks later, with the
emulators' own command logs (bounded, for tests to read) emptied at both."""

from __future__ import annotations

import gc
import os
import tracemalloc
from dataclasses import replace
from typing import Any

from rich.console import Console

from drivers.clock import SimClock
from p3dx_hil.compose import embedded
from p3dx_hil.compose.runner import run_experiment
from p3dx_hil.config.run import default_config
from p3dx_hil.core.listener import Listener
from p3dx_hil.output.telemetry import Telemetry

WARM_UP, FIRST, LAST = 200, 600, 1400  # steps: tracing starts, then the two snapshots
OURS = (tracemalloc.Filter(False, tracemalloc.__file__),)


class Held(Listener):
    """Snapshots of what is held, at steps FIRST and LAST."""

    def __init__(self, fleets: list[Any]) -> None:
        self.fleets = fleets
        self.snapshots: list[tracemalloc.Snapshot] = []

    def on_tick(self, tick) -> None:
        if tick.step == WARM_UP:
            tracemalloc.start(1)  # one frame: cheap enough for a test
        elif tick.step in (FIRST, LAST):
            for fleet in self.fleets:  # the emulators' logs: what they were sent, and when
                for robot in fleet.robots.values():
                    robot.firmware.log.clear()
                    robot.firmware.sip_lateness.clear()
                    robot.firmware.sip_sent.clear()
            gc.collect()
            self.snapshots.append(tracemalloc.take_snapshot().filter_traces(OURS))
            if tick.step == LAST:
                tracemalloc.stop()


def test_a_long_run_holds_nothing_per_tick(tmp_path, monkeypatch):
    fleets: list[Any] = []
    start_embedded = embedded.start_embedded

    def keeping(*args, **kwargs):
        fleets.append(start_embedded(*args, **kwargs))
        return fleets[-1]

    monkeypatch.setattr(embedded, "start_embedded", keeping)
    held = Held(fleets)
    with open(os.devnull, "w") as devnull:
        plain = Telemetry(Console(file=devnull, force_terminal=False))  # the dashboard's plain lines
        config = replace(default_config(), steps=LAST + 1)
        result, _ = run_experiment(config, clock=SimClock(), run_dir=tmp_path / "run", listeners=[plain, held])
    assert result.completed
    diff = held.snapshots[1].compare_to(held.snapshots[0], "lineno")
    top = "\n".join(f"{d.size_diff:+} B {d.count_diff:+} blocks at {d.traceback}" for d in diff[:5])
    ticks = LAST - FIRST
    # Something kept every tick is a block a tick at one line (800 here); the interpreter's and numpy's own
    # caches (the float free list among them: a float freed to it stays counted at the line that made it)
    # leave 40-120 blocks a line, once 207 (a CI run), and ~40 kB in all, however long the run (measured to
    # 2400 ticks).
    assert max(d.count_diff for d in diff) < ticks / 2, top
    assert sum(d.size_diff for d in diff) < 100 * ticks, top


def test_a_real_time_episode_leaves_nothing_alive_after_it(tmp_path):
    # issue 25 #8: each real-time run's start froze the collector's objects (shorter pauses), and nothing let them
    # go: an episode's parts in reference cycles, alive at the next episode's start, were never collected
    # (~0.25 MB an episode of `learn`).
    import weakref

    from drivers.clock import WallClock
    from p3dx_hil.learning.env import FormationEnv

    env = FormationEnv(steps=3, clock=WallClock(), run_dir=tmp_path)
    kept, frozen = [], []
    for episode in range(3):
        env.reset(seed=episode)
        experiment = env.experiment
        assert experiment is not None
        kept += [weakref.ref(experiment), weakref.ref(experiment.recorder),
                 *(weakref.ref(r.driver) for r in experiment.robots)]
        frozen.append(gc.get_freeze_count())  # the run's pauses stay short: its objects are frozen while it goes
        del experiment
        while env.agents:
            env.step({})
    env.close()
    gc.collect()
    assert min(frozen) > 0
    alive = [type(ref()).__name__ for ref in kept if ref() is not None]
    assert not alive, f"alive after their episodes: {alive}"
