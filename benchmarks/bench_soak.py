"""Memory over a long run: the two-robot experiment for N simulated minutes, lock-step on a SimClock.

    python benchmarks/bench_soak.py [--minutes 60] [--trace] [--emulator-log N] [--quick]

Prints, at every simulated minute, the process's RSS and the commands the embedded emulators keep in
their logs (`Firmware.log`, 100 000 commands a robot as shipped; `--emulator-log N` bounds it, and the
SIP lateness log, at N instead: what is left is the host's). With `--trace`, also the memory tracemalloc
sees allocated outside `mock_robot/` and still held (the run loop, the recorder, the statistics, the
telemetry, the drivers; the clock's time stamps the emulators' logs hold count here too). Ends with the
growth from minute 1 to the last.

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: one simulated minute; the same lines printed.
"""

from __future__ import annotations

import argparse
import gc
import time
import tracemalloc
from collections import deque
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

from drivers.clock import SimClock
from p3dx_hil.compose import embedded
from p3dx_hil.compose.runner import run_experiment
from p3dx_hil.config.run import default_config
from p3dx_hil.core.listener import Listener
from p3dx_hil.core.snapshot import TickSnapshot

QUICK = {"minutes": 1}  # --quick

TICKS_A_MINUTE = 600  # at the run's 10 Hz
HOST = (tracemalloc.Filter(False, "*/mock_robot/*", all_frames=True),)


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Minutes(Listener):
    """Measures once a simulated minute, between two ticks."""

    def __init__(self, fleets: list[Any], trace: bool) -> None:
        self.fleets, self.trace = fleets, trace
        self.rows: list[tuple[int, float, int, float]] = []
        self.started = time.perf_counter()

    def on_tick(self, tick: TickSnapshot) -> None:
        if tick.step % TICKS_A_MINUTE:
            return
        gc.collect()
        logged = sum(len(r.firmware.log) for fleet in self.fleets for r in fleet.robots.values())
        host = float("nan")
        if self.trace:
            host = sum(s.size for s in tracemalloc.take_snapshot().filter_traces(HOST).statistics("filename")) / 1e6
        minute = tick.step // TICKS_A_MINUTE
        self.rows.append((minute, rss_mb(), logged, host))
        print(f"minute {minute:3d}  RSS {rss_mb():7.1f} MB  emulator logs {logged:7d} commands"
              + (f"  host-side traced {host:6.2f} MB" if self.trace else "")
              + f"  ({time.perf_counter() - self.started:5.0f} s wall)", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=int, default=60, help="simulated minutes to run (default 60)")
    parser.add_argument("--trace", action="store_true", help="also trace allocations (slower)")
    parser.add_argument("--emulator-log", type=int, metavar="N", help="keep N entries in each emulator's logs")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    fleets: list[Any] = []
    start_embedded = embedded.start_embedded

    def keeping(*a: Any, **k: Any) -> Any:  # the fleet, to count what its emulators keep
        fleet = start_embedded(*a, **k)
        fleets.append(fleet)
        if args.emulator_log is not None:
            for robot in fleet.robots.values():
                robot.firmware.log = deque(robot.firmware.log, maxlen=args.emulator_log)
                robot.firmware.sip_lateness = deque(robot.firmware.sip_lateness, maxlen=args.emulator_log)
        return fleet

    embedded.start_embedded = keeping  # type: ignore[assignment]
    if args.trace:
        tracemalloc.start(8)
    minutes = Minutes(fleets, args.trace)
    config = replace(default_config(), steps=args.minutes * TICKS_A_MINUTE)
    with TemporaryDirectory() as run_dir:
        result, _fleet = run_experiment(config, clock=SimClock(), run_dir=run_dir, listeners=[minutes])
    print(f"stopped: {result.stop_reason} after {result.steps} steps")
    first, last = minutes.rows[0], minutes.rows[-1]
    print(f"growth minute {first[0]} -> {last[0]}: RSS {last[1] - first[1]:+.1f} MB, emulator logs "
          f"{last[2] - first[2]:+d} commands" + (f", host-side traced {last[3] - first[3]:+.3f} MB" if args.trace else ""))


if __name__ == "__main__":
    main()
