"""One of N `p3dx-hil agent` processes killed mid-run: how long until every other robot has taken its stop?

    python benchmarks/bench_agents_kill.py [--robots 8] [--runs 5] [--signals kill,freeze] [--learners] [--quick]

Each run: N emulated robots in this process behind real TCP sockets, N agent processes (one robot each, Zenoh on
127.0.0.1: configs/run/wedge_8_agents.yaml, or configs/run/ring_16_sim.yaml for 16), and once the team is
driving (15 ticks recorded) one agent is sent a signal, a different one each run (`--learners`: N `p3dx-hil learn
--robot` processes instead, configs/learn/wedge_8_agents.yaml or ring_16.yaml, their robots simulators, the signal
15 ticks into the first episode):
- kill (SIGKILL): the process dies, its sockets close; its peers see its Zenoh session end;
- freeze (SIGSTOP): the process stands still, its sockets open, as a laptop that hung; its peers have only its
  silence (`agents.peer_timeout`, 0.5 s) to go on. Once the others are done it is resumed and terminated (SIGTERM:
  its robot stopped too).
For each other robot, the time from the signal to its stop (VEL 0, RVEL 0, ENABLE 0) as its own firmware logged
it. Prints one line a run and, per signal, the median, 90th percentile and max over every robot of every run,
with the machine's load average before and after.

`--quick`: the suite's short mode (tests/test_benchmarks.py): one kill of one of 8; the same lines printed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the fleet and the stop's judge are the tests' (tests/fleet.py)
import fleet  # noqa: E402

REQUIRES = ("zenoh",)
QUICK = {"runs": 1, "signals": "kill"}  # --quick
SIGNALS = {"kill": signal.SIGKILL, "freeze": signal.SIGSTOP}


@dataclass(frozen=True)
class Team:
    """What the processes run: `p3dx-hil agent` on a run config, or `p3dx-hil learn --robot` on a learn config
    (its robots simulators: a session keeps them connected), and the run folder under each process's `--out`
    whose ticks say the team is driving."""

    command: str
    configs: dict[int, Path]
    args: tuple[str, ...]
    run: str = ""

    @property
    def simulators(self) -> bool:
        return self.command == "learn"


AGENTS = Team("agent", {8: ROOT / "configs" / "run" / "wedge_8_agents.yaml",
                        16: ROOT / "configs" / "run" / "ring_16_sim.yaml"}, ("--steps", "300"))
LEARNERS = Team("learn", {8: ROOT / "configs" / "learn" / "wedge_8_agents.yaml",
                          16: ROOT / "configs" / "learn" / "ring_16.yaml"}, ("--episodes", "1", "--steps", "300"),
                "episodes/episode-0001")


def one_run(folder: Path, team: Team, n: int, victim: str, how: str) -> tuple[dict[str, float], Counter[str]]:
    """The seconds from the signal to each other robot's stop (inf: it took none), and how the other agents
    learnt of it (`how_told`)."""
    servers = fleet.emulators(n, simulator=team.simulators)
    try:
        path = fleet.agents_yaml(team.configs[n], folder, [s.url for s in servers], start_timeout=120.0)
        agents = fleet.Fleet(path, [f"r{i}" for i in range(n)], folder, team.command, team.args).start()
        try:
            agents.wait_for_ticks(victim, 15, timeout=180, run=team.run)
            sent = agents.kill(victim, SIGNALS[how])
            for name, proc in agents.procs.items():
                if name != victim:
                    proc.wait(timeout=60)
        finally:
            agents.stop(10.0)  # the frozen one is killed here
        stops = {name: fleet.stop_received_at(s.firmware, sent) for name, s in zip(agents.names, servers, strict=True)}
        told = Counter(how_told(agents.out(name) / team.run) for name in agents.names if name != victim)
        return {name: np.inf if at is None else at - sent for name, at in stops.items() if name != victim}, told
    finally:
        for s in servers:
            s.stop()


def how_told(run: Path) -> str:
    """How an agent learnt of the victim, by its run's stop reason: its session gone, its silence, or another agent
    telling it first."""
    try:
        reason = json.loads((run / "summary.json").read_text())["stop_reason"]
    except (OSError, ValueError, KeyError):
        return "no summary"
    if "agent stopped" in reason:
        return "told by another agent"
    return "session gone" if "is gone" in reason else "silence" if "no message" in reason else reason


def load() -> str:
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, choices=sorted(AGENTS.configs), default=8)
    parser.add_argument("--learners", action="store_true", help="`learn --robot` processes (one episode, simulator "
                                                                "robots) instead of `agent` processes")
    parser.add_argument("--runs", type=int, default=5, help="runs per signal")
    parser.add_argument("--signals", default="kill,freeze", help="comma-separated: " + ", ".join(SIGNALS))
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    hows = args.signals.split(",")
    if not set(hows) <= set(SIGNALS):
        parser.error(f"--signals: {args.signals!r}, allowed a comma-separated list of {', '.join(SIGNALS)}")
    n, team = args.robots, LEARNERS if args.learners else AGENTS
    print(f"{n} {team.command} processes on TCP emulators, {args.runs} run(s) per signal; {os.cpu_count()} cores, {load()}",
          flush=True)
    for how in hows:
        every: list[float] = []
        told: Counter[str] = Counter()
        for k in range(args.runs):
            victim = f"r{(3 * k + n // 2 + 1) % n}"  # a different robot each run, the pinned ones among them
            with tempfile.TemporaryDirectory() as folder:
                late, heard = one_run(Path(folder), team, n, victim, how)
            every += late.values()
            told += heard
            ms = " ".join(f"{name} {1000 * t:.0f}" for name, t in late.items())
            print(f"{how} {victim}: each other robot's stop after (ms): {ms}; max {1000 * max(late.values()):.0f} ms",
                  flush=True)
        t = 1000 * np.array(every)
        print(f"{how}: {len(t)} stops, median {np.median(t):.0f} ms, p90 {np.percentile(t, 90):.0f} ms, "
              f"max {t.max():.0f} ms ({np.sum(t >= 600)} at or past 600 ms); {load()}", flush=True)
        print(f"{how}: the others learnt of it by " + ", ".join(f"{k} ({v})" for k, v in told.most_common()), flush=True)


if __name__ == "__main__":
    main()
