"""Memory over a long learning session: `learn` in real time on the two embedded robots, the stop rule off.

    python benchmarks/bench_learn_soak.py [--minutes 60] [--steps 300] [--warmup 5] [--quick]

configs/learn/two_robot.yaml with `stop_tolerance: 0` and as many episodes of `--steps` ticks (at 10 Hz) as fill
`--minutes` of wall time, on the wall clock as `p3dx-hil learn` without `--fast` runs them (each episode's start
collects and freezes the collector's objects, its close lets them go). Prints after each episode the process's RSS
(after a gc.collect()), the objects the collector tracks and those frozen; a thread samples the RSS every 10 s. Ends
with the RSS growth fitted by least squares after the first `--warmup` minutes: MB/h over the time samples, MB an
episode over the episode samples.

`--quick`: the suite's short mode (tests/test_benchmarks.py), ~10 s: episodes of 10 ticks for 6 s; the same lines.
"""

from __future__ import annotations

import argparse
import gc
import math
import threading
import time
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

from controllers.experience import EpisodeRecord
from drivers.clock import WallClock
from p3dx_hil.cli.options import available_controllers
from p3dx_hil.config.learn import load_learn_config, with_overrides
from p3dx_hil.learning.session import learn

QUICK = {"minutes": 0.1, "steps": 10, "warmup": 0.0}  # --quick
CONFIG = Path(__file__).resolve().parents[1] / "configs" / "learn" / "two_robot.yaml"
SAMPLE_S = 10.0


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def slope(x: list[float], y: list[float]) -> float:
    """The least-squares slope of y on x; nan under two points."""
    return float(np.polyfit(x, y, 1)[0]) if len(x) >= 2 and max(x) > min(x) else math.nan


class Samples:
    """The RSS every SAMPLE_S s of wall time, on a thread, until stopped."""

    def __init__(self, started: float) -> None:
        self.started, self.rows = started, [(0.0, rss_mb())]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        while not self._stop.wait(SAMPLE_S):
            self.rows.append((time.perf_counter() - self.started, rss_mb()))

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        self.rows.append((time.perf_counter() - self.started, rss_mb()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0, help="wall minutes of episodes (default 60)")
    parser.add_argument("--steps", type=int, default=300, help="ticks an episode (default 300, the config's 30 s)")
    parser.add_argument("--warmup", type=float, default=5.0, help="minutes left out of the fit (default 5)")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    config = with_overrides(load_learn_config(CONFIG, available_controllers()), args.steps)
    config = replace(config, training=replace(config.training, stop_tolerance=0.0))
    episodes = max(2, math.ceil(args.minutes * 60 / (args.steps * config.run.dt)))
    started = time.perf_counter()
    per_episode: list[tuple[int, float, float]] = []  # episode, wall s, RSS MB

    def measured(record: EpisodeRecord, total: int) -> None:
        gc.collect()
        wall, rss = time.perf_counter() - started, rss_mb()
        per_episode.append((record.episode, wall, rss))
        print(f"episode {record.episode:4d}/{total}  RSS {rss:7.1f} MB  tracked {len(gc.get_objects()):7d} objects  "
              f"frozen {gc.get_freeze_count():7d}  ({wall:6.0f} s wall, {record.ended or 'completed'})", flush=True)

    samples = Samples(started)
    with TemporaryDirectory() as folder:
        result = learn(config, Path(folder) / "learn", clock=WallClock(), episodes=episodes, progress=measured)
    samples.stop()
    print(f"stopped: {result.stopped or 'all episodes'} after {len(result.records)} episodes, "
          f"{time.perf_counter() - started:.0f} s wall")
    warm = args.warmup * 60
    timed = [(t, r) for t, r in samples.rows if t >= warm]
    kept = [(e, r) for e, t, r in per_episode if t >= warm] or [(e, r) for e, _, r in per_episode]
    if len(timed) < 2:  # a short run: its episodes' samples, by their wall time
        timed = [(t, r) for _, t, r in per_episode if t >= warm] or [(t, r) for _, t, r in per_episode]
    hours = [t / 3600 for t, _ in timed]
    print(f"RSS {per_episode[0][2]:.1f} MB after episode 1 -> {per_episode[-1][2]:.1f} MB after episode "
          f"{per_episode[-1][0]}; fitted after {args.warmup:g} min: {slope(hours, [r for _, r in timed]):+.2f} MB/h "
          f"({len(timed)} samples), {slope([float(e) for e, _ in kept], [r for _, r in kept]) * 1000:+.1f} kB an episode")


if __name__ == "__main__":
    main()
