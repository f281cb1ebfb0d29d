"""FormationEnv in the RL community's pipeline, unchanged: SuperSuit's vector envs and Stable-Baselines3's PPO.

    pip install -e '.[rl-baselines]'   # stable-baselines3, supersuit, torch==2.13.0 (CPU)
    python benchmarks/bench_rl.py [--timesteps 300000] [--steps 200] [--seeds 10] [--copies 2] [--seed 0]

The standard multi-agent recipe (parameter sharing: every agent is one entry of the vector env, one policy for
all): `ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), copies, num_cpus=0,
base_class="stable_baselines3")`, VecMonitor, VecNormalize, PPO. Prints the env's steps per second alone and
through the wrappers (ticks of one formation, CPU time of this process), then the trained policy's return (per
agent, summed over the episode), final separation error and how its episodes ended, over fixed seeds, beside
the zero policy's and the shipped actor's on the same starts.

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: the steps/s at 30-tick episodes,
1000 samples of PPO and 2 seeds where stable-baselines3 is installed (the default suite has no torch).
"""

from __future__ import annotations

import argparse
import collections
import time

import numpy as np

from controllers.pretrained import load_pretrained
from p3dx_hil.config.run import default_config
from p3dx_hil.learning.env import FormationEnv

QUICK = {"timesteps": 1000, "steps": 30, "seeds": 2}  # --quick

def steps_per_second(steps: int) -> float:
    """Ticks per CPU second of one env, recording off, random actions in its box (resets included)."""
    env = FormationEnv(steps=steps, record=False, seed=0)
    rng = np.random.default_rng(0)
    start, ticks = time.process_time(), 0
    while ticks < 2000:
        env.reset()
        while env.agents:
            env.step({a: rng.uniform(-env.action_bound, env.action_bound, 2) for a in env.agents})
            ticks += 1
    rate = ticks / (time.process_time() - start)
    env.close()
    return rate


def vec_env(steps: int, copies: int, seed: int | None = None, base_class: str = "stable_baselines3"):
    import supersuit as ss

    env = FormationEnv(steps=steps, record=False, seed=seed)
    return ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), copies, num_cpus=0, base_class=base_class)


def wrapped_steps_per_second(steps: int, copies: int) -> float:
    """Ticks (of one formation) per CPU second through SuperSuit's wrappers, random actions."""
    try:
        import stable_baselines3  # noqa: F401
        base_class = "stable_baselines3"
    except ImportError:  # the default suite's: SuperSuit without torch
        base_class = "gymnasium"
    venv = vec_env(steps, copies, seed=0, base_class=base_class)
    venv.reset()
    rng = np.random.default_rng(0)
    bound = venv.action_space.high
    start, n = time.process_time(), 0
    while n * copies < 2000:
        venv.step(rng.uniform(-bound, bound, (venv.num_envs, 2)).astype(np.float32))
        n += 1
    rate = n * copies / (time.process_time() - start)
    venv.close()
    return rate


def train(timesteps: int, steps: int, copies: int, seed: int = 0):
    """PPO with parameter sharing on the vector env, observations and rewards normalised."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    set_random_seed(seed)  # torch's and numpy's: PPO(seed=) would call ConcatVecEnv.seed, which SuperSuit lacks
    venv = VecNormalize(VecMonitor(vec_env(steps, copies, seed=seed)), gamma=0.99)
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=256, learning_rate=3e-4, gamma=0.99, verbose=0)
    model.learn(timesteps)
    venv.training = False
    return model, venv


def evaluate(policy, steps: int, seeds: range) -> dict[str, object]:
    """`policy(obs: {agent: (obs,)}) -> {agent: (2,)}` over the seeds: return per agent, final separation
    error, episode ends."""
    env = FormationEnv(steps=steps, record=False)
    returns, errors, ends = [], [], collections.Counter()
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, info = 0.0, {}
        while env.agents:
            obs, rewards, _, _, infos = env.step(policy(obs))
            total += float(np.mean(list(rewards.values())))
            info = next(iter(infos.values()))
        returns.append(total)
        errors.append(info.get("separation_error", float("nan")))
        ends[info.get("stop_kind", "completed")] += 1
    env.close()
    return {"return": float(np.mean(returns)), "final_error_m": float(np.mean(errors)), "ends": dict(ends)}


def ppo_policy(model, venv):
    def act(obs):
        names = list(obs)
        batch = venv.normalize_obs(np.stack([obs[a] for a in names]))
        actions, _ = model.predict(batch, deterministic=True)
        return dict(zip(names, actions, strict=True))
    return act


def shipped_policy():
    policy = load_pretrained(default_config().controller).policy()
    return lambda obs: {a: -policy.k_q * o[:2].astype(float) - policy.k_p * o[2:4].astype(float) for a, o in obs.items()}


def zero_policy(obs):
    return {a: np.zeros(2) for a in obs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=300_000,
                        help="PPO's samples (agent steps); 150k do not reliably learn to keep clear (docs/rl-environment.md)")
    parser.add_argument("--seed", type=int, default=0, help="training seed (torch, numpy, the env's starts)")
    parser.add_argument("--steps", type=int, default=200, help="ticks per episode")
    parser.add_argument("--seeds", type=int, default=10, help="evaluation episodes (seeds 1000...)")
    parser.add_argument("--copies", type=int, default=2, help="env copies concatenated by SuperSuit")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    rate = steps_per_second(args.steps)
    print(f"FormationEnv alone (2 embedded robots, record off): {rate:6.0f} steps/s ({1000 / rate:.2f} ms a step)")
    try:
        import supersuit  # noqa: F401
    except ImportError:
        print("through SuperSuit's vector envs: not measured (pip install -e '.[test]' or '.[rl-baselines]')")
        return
    print(f"through pettingzoo_env_to_vec_env_v1 + concat_vec_envs_v1 x{args.copies}: "
          f"{wrapped_steps_per_second(args.steps, args.copies):6.0f} steps/s")
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        print("PPO: not trained (stable-baselines3 and torch: pip install -e '.[rl-baselines]')")
        return
    seeds = range(1000, 1000 + args.seeds)
    start = time.perf_counter()
    model, venv = train(args.timesteps, args.steps, args.copies, seed=args.seed)
    print(f"PPO, {args.timesteps} samples, parameter sharing, VecNormalize: trained in {time.perf_counter() - start:.0f} s")
    for label, policy in (("PPO", ppo_policy(model, venv)), ("zero policy", zero_policy), ("shipped actor", shipped_policy())):
        out = evaluate(policy, args.steps, seeds)
        print(f"{label:>13}: return {out['return']:8.1f} per agent, final separation error "
              f"{out['final_error_m'] * 100:5.1f} cm, ends {out['ends']}")


if __name__ == "__main__":
    main()
