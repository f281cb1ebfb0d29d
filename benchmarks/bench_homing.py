"""What `reset: drive` costs: a learning session whose robots are driven back to each episode's starts; prints figures.

    python benchmarks/bench_homing.py [--episodes 10] [--steps 300] [--robots 2|4] [--quick]
    python benchmarks/bench_homing.py --orders 2,4,8,16,32,64


Learns with configs/learn/two_robot.yaml or configs/learn/four_robot.yaml, its embedded robots told
`simulator: false` (the real-robot path: no SIM_SET_POSE, each start reached by driving) and `reset: drive`,
lock-step (`learn --fast`). Per episode: the reset's simulated seconds (the drive's run,
`homing/summary.json`; on real robots the same in real time) and wall seconds (this process, the machine
may be shared), and how far each robot truly stood from its start when the episode began (the emulator's
truth: the drive's residual plus the odometry's drift).

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: one episode of 30 ticks; the same lines printed.

`--orders` times `homing_order` alone (no robots) for each N, best of 5, at the shipped configs' clearance:
on a ring of N robots 3 m apart each driving to its neighbour's place, one leaving the ring (the only order
is from the leaver back: an exhaustive search through the permutations would try nearly all N! first), and
on the ring with each robot driving to a fresh start drawn as an episode's (a reset as `learn` makes it; how
many of 20 draws have an order is printed beside it).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import ClassVar

import numpy as np
import yaml

import p3dx_hil.learning.session as learn_module
from controllers.homing import Blocked, homing_order
from controllers.scenarios import ring_scenario, sample_initial_states
from p3dx_hil.config.learn import load_learn_config
from p3dx_hil.learning.env import FormationEnv
from p3dx_hil.learning.session import learn

QUICK = {"episodes": 1, "steps": 30}  # --quick

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
LEARN_CONFIGS = {2: CONFIGS / "learn" / "two_robot.yaml", 4: CONFIGS / "learn" / "four_robot.yaml"}


class Timed(FormationEnv):
    """Each reset's wall seconds and each robot's true distance (m) and heading error (deg) from its start."""

    resets: ClassVar[list[tuple[float, list[tuple[float, float]]]]] = []

    def reset(self, seed=None, options=None):
        wall = time.perf_counter()
        out = super().reset(seed=seed, options=options)
        wall = time.perf_counter() - wall
        assert self.experiment is not None and self.fleet is not None
        off = []
        for rc in self.experiment.config.robots:
            x, y, theta = self.fleet.robots[rc.name].true_world_pose()
            off.append((math.dist((x, y), rc.start_pose[:2]),
                        math.degrees(abs(math.remainder(theta - rc.start_pose[2], math.tau)))))
        Timed.resets.append((wall, off))
        return out


CLEAR = 0.74  # m, the shipped configs' clearance (safety distance, braking reach, tolerance)


def best_seconds(poses: list, goals: list, repeats: int = 5) -> tuple[float, list[int] | Blocked]:
    times, out = [], homing_order(poses, goals, CLEAR)
    for _ in range(repeats):
        start = time.perf_counter()
        out = homing_order(poses, goals, CLEAR)
        times.append(time.perf_counter() - start)
    return min(times), out


def orders(sizes: list[int]) -> None:
    print(f"homing_order, clearance {CLEAR} m, best of 5")
    print(f"{'robots':>6} {'neighbour places s':>19} {'episode resets s':>17} {'with an order':>14}")
    for n in sizes:
        scenario = ring_scenario(n)
        poses = [(x, y, 0.0) for x, y in scenario.starts]
        x, y = scenario.starts[-1]
        out = 1.0 + 1.5 / math.hypot(x, y)  # 1.5 m further from the ring's centre
        shifted = [*poses[1:], (out * x, out * y, 0.0)]
        chain, order = best_seconds(poses, shifted)
        assert order == list(range(n - 1, -1, -1)), order
        rng = np.random.default_rng(0)
        resets, found = [], 0
        for _ in range(20):
            q, _ = sample_initial_states(rng, scenario)
            seconds, out = best_seconds(poses, [(float(a), float(b), 0.0) for a, b in q])
            resets.append(seconds)
            found += not isinstance(out, Blocked)
        print(f"{n:>6} {chain:>19.2e} {max(resets):>17.2e} {found:>11d}/20", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--steps", type=int, default=300, help="ticks per episode (the configs': 300)")
    parser.add_argument("--robots", type=int, choices=sorted(LEARN_CONFIGS), default=2)
    parser.add_argument("--orders", help="time homing_order alone for these robot counts (e.g. 2,4,8,16)")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    if args.orders:
        orders([int(x) for x in args.orders.split(",")])
        return
    source = LEARN_CONFIGS[args.robots]
    data = yaml.safe_load(source.read_text())
    for robot in data["robots"]:
        robot["simulator"] = False
    data["learning"].update(reset="drive", steps=args.steps)
    learn_module.FormationEnv = Timed  # type: ignore[misc]
    with TemporaryDirectory() as tmp:
        path = Path(tmp) / "learn.yaml"
        path.write_text(yaml.safe_dump(data))
        config = load_learn_config(path)
        result = learn(config, Path(tmp) / "l", episodes=args.episodes)
        sims = [json.loads((Path(tmp) / "l" / "episodes" / f"episode-{k:04d}" / "homing" / "summary.json")
                           .read_text())["duration_s"] for k in range(1, len(result.records) + 1)]
    print(f"{source.name}, robots told simulator: false, reset: drive, {args.steps} ticks an episode, lock-step")
    print("episode  reset sim s  reset wall s  an episode's sim s  true distance from start (cm) / heading (deg)")
    for k, (sim, (wall, off)) in enumerate(zip(sims, Timed.resets, strict=False), 1):
        far = "  ".join(f"{d * 100:4.1f} / {h:3.1f}" for d, h in off)
        print(f"{k:7d}  {sim:11.1f}  {wall:12.2f}  {result.records[k - 1].steps * config.run.dt:18.1f}  {far}")
    later = sims[1:] or sims
    print(f"mean reset after the first: {sum(later) / len(later):.1f} s simulated, "
          f"{sum(w for w, _ in Timed.resets[1:]) / max(len(Timed.resets) - 1, 1):.2f} s wall; "
          f"largest true distance from a start {max(d for _, off in Timed.resets for d, _ in off) * 100:.1f} cm; "
          f"ended: {result.summary['ended']}, stopped: {result.stopped}")


if __name__ == "__main__":
    main()
