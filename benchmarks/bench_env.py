"""FormationEnv steps per second against `run --fast` ticks per second, on the same embedded robots, lock-step.

    python benchmarks/bench_env.py [--steps 500] [--repeat 3] [--record-off-only] [--quick]

Both drive the same loop; the environment adds the observation, the reward, the info and eq. 22 again for
the given actions. Each figure is the best of `--repeat` runs (whole episodes, setup included), in CPU time
of this process; the environment's own work per step (outside the loop's sense, act and wait) is measured
inside the same episodes, so it does not depend on two runs taken apart on a shared machine. Then the env as an
RL user trains on it: `FormationEnv(record=False)` (no run folder), against the same with `record.mcap` off and on,
alone and through SuperSuit's vector envs (`pettingzoo_env_to_vec_env_v1` + `concat_vec_envs_v1` x2, random actions
in the box; steps of each copy per CPU second), 2 robots.

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: 50 steps, once; the same lines printed.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

from controllers.pretrained import load_pretrained
from drivers.clock import SimClock
from p3dx_hil.compose.runner import run_experiment
from p3dx_hil.config.run import RunConfig, default_config, load_run_config
from p3dx_hil.core.loop import Experiment
from p3dx_hil.learning.env import FormationEnv

QUICK = {"steps": 50, "repeat": 1}  # --quick

FOUR = Path(__file__).resolve().parent.parent / "configs" / "run" / "four_robot_sim.yaml"


def run_fast(config: RunConfig) -> float:
    with TemporaryDirectory() as tmp:
        start = time.process_time()
        run_experiment(config, clock=SimClock(), run_dir=tmp)
        return config.steps / (time.process_time() - start)


def env_only(config: RunConfig, record: bool) -> float:
    """Steps per CPU second of whole episodes (reset included) of the env alone, the shipped actor's actions."""
    policy = load_pretrained(config.controller).policy()
    with TemporaryDirectory() as tmp:
        env = FormationEnv(config, run_dir=tmp, record=record)
        start, steps = time.process_time(), 0
        obs, _ = env.reset(options={"starts": [r.start_pose for r in config.robots], "emulator_seed": config.emulator.seed})
        while env.agents:
            obs, *_ = env.step({a: -policy.k_q * o[:2] - policy.k_p * o[2:4] for a, o in obs.items()})
            steps += 1
        rate = steps / (time.process_time() - start)
        env.close()
        return rate


def through_supersuit(config: RunConfig, steps: int) -> float | None:
    """Env steps (of each copy) per CPU second through SuperSuit's vector envs, two copies, `record=False`: the
    RL recipe's pipeline (docs/rl-environment.md). None without supersuit."""
    try:
        import supersuit as ss
    except ImportError:
        return None
    env = FormationEnv(config, record=False, seed=0)
    venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0, base_class="gymnasium")
    venv.reset(seed=0)
    rng, agents = np.random.default_rng(0), venv.num_envs
    actions = rng.uniform(-env.action_bound, env.action_bound, (steps, agents, 2)).astype(np.float32)
    start = time.process_time()
    for k in range(steps):
        venv.step(actions[k])
    rate = 2 * steps / (time.process_time() - start)
    venv.close()
    env.close()
    return rate


def env_steps(config: RunConfig) -> tuple[float, float]:
    """Steps per CPU second, and the CPU time a step spends in the environment itself (outside the loop)."""
    policy = load_pretrained(config.controller).policy()
    in_loop = [0.0]
    timed = {name: getattr(Experiment, name) for name in ("act", "wait", "sense")}

    def timing(method):
        def run(self, *args, **kwargs):
            start = time.process_time()
            try:
                return method(self, *args, **kwargs)
            finally:
                in_loop[0] += time.process_time() - start
        return run

    for name, method in timed.items():
        setattr(Experiment, name, timing(method))
    try:
        with TemporaryDirectory() as tmp:
            start = time.process_time()
            env = FormationEnv(config, run_dir=tmp)
            obs, _ = env.reset(options={"starts": [r.start_pose for r in config.robots],
                                        "emulator_seed": config.emulator.seed})
            steps, in_loop[0], stepping = 0, 0.0, time.process_time()
            while env.agents:
                obs, *_ = env.step({a: -policy.k_q * o[:2] - policy.k_p * o[2:4] for a, o in obs.items()})
                steps += 1
            own = (time.process_time() - stepping - in_loop[0]) / steps
            env.close()
            return steps / (time.process_time() - start), own
    finally:
        for name, method in timed.items():
            setattr(Experiment, name, method)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    parser.add_argument("--record-off-only", action="store_true", help="only the env's steps/s, recording on and off")
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    for label, config in (("2 robots", default_config()), ("4 robots", load_run_config(str(FOUR)))):
        config = replace(config, steps=args.steps)
        on, off = (replace(config, record=replace(config.record, mcap=m)) for m in (True, False))
        rates = [max(env_only(c, r) for _ in range(args.repeat)) for c, r in ((on, True), (off, True), (off, False))]
        print(f"{label}: FormationEnv {rates[0]:5.0f} steps/s recording with run.mcap, {rates[1]:5.0f} without, "
              f"{rates[2]:5.0f} with record=False ({1e3 / rates[2]:.2f} ms a step)")
    vector = max((through_supersuit(replace(default_config(), steps=args.steps), args.steps) or 0.0)
                 for _ in range(args.repeat))
    if vector:
        print(f"2 robots: FormationEnv(record=False) through SuperSuit's vector envs (x2) {vector:5.0f} steps/s of a copy")
    if args.record_off_only:
        return
    for label, config in (("2 robots", default_config()), ("4 robots", load_run_config(str(FOUR)))):
        config = replace(config, steps=args.steps, record=replace(config.record, mcap=True))
        fast = max(run_fast(config) for _ in range(args.repeat))
        env, own = max(env_steps(config) for _ in range(args.repeat))
        print(f"{label}: run --fast {fast:5.0f} ticks/s, FormationEnv {env:5.0f} steps/s "
              f"({100 * (fast / env - 1):+.1f} %); a step's own work outside the loop {own * 1e3:.3f} ms "
              f"= {100 * own * fast:.1f} % of a tick")


if __name__ == "__main__":
    main()
