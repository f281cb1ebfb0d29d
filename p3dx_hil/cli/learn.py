"""`p3dx-hil learn CONFIG`: the robots learn the formation controller by experience (the paper's Sections IV-V).

Episodes of the consensus actor-critic on the config's robots through the PettingZoo environment: each tick
every agent's actor acts on its measured local error (plus the bounded excitation), its critic and actor
take one step, and the agents gossip their weights. Writes the learning folder (`p3dx_hil.learning.session`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from controllers.experience import EpisodeRecord
    from drivers.clock import Clock
    from p3dx_hil.config.learn import LearnConfig

# The session's modules (the environment, the run loop, the filter: filterpy and scipy) are imported by `main`:
# `learn --help` builds its parser from argparse alone.


def configure(parser: argparse.ArgumentParser, name: str = "learn") -> None:
    parser.add_argument("config", help="learn config YAML (configs/learn/*.yaml): a run config with a learning block")
    parser.add_argument("--fast", action="store_true", help="lock-step simulated time (embedded robots only)")
    parser.add_argument("--episodes", type=int, help="override learning.episodes")
    parser.add_argument("--steps", type=int, help="override the ticks of each episode")
    parser.add_argument("--from", dest="initial", metavar="ACTOR",
                        help="fine-tune a shipped actor (a name) or a learned one (a .npz) instead of the initial policy")
    parser.add_argument("--out", type=Path, help="the learning folder (default: runs/<timestamp>-learn/)")
    parser.add_argument("--resume", type=Path, metavar="DIR", help="go on from a learning folder's last episode")
    parser.add_argument("--robot", help="this laptop's robot: learn its own row, the others' agents over Zenoh "
                                        "(the config's agents section)")


def main(args: argparse.Namespace) -> int:
    from drivers.clock import SimClock, WallClock
    from p3dx_hil.agents.protocol import WHOLE, Part
    from p3dx_hil.agents.transport import ZenohTransport
    from p3dx_hil.cli import signalled
    from p3dx_hil.cli.agent import endpoints
    from p3dx_hil.cli.options import available_controllers
    from p3dx_hil.config.learn import load_learn_config, with_overrides
    from p3dx_hil.core.signals import Terminated
    from p3dx_hil.learning.session import learn
    from p3dx_hil.record.folder import new_run_dir

    config = with_overrides(load_learn_config(args.config, available_controllers()), args.steps)
    _check(config, args)
    suffix = "-learn" if args.robot is None else f"-learn-{args.robot}"
    out = args.resume or args.out or new_run_dir(config.run.record.out_dir, suffix=suffix)
    total = args.episodes if args.episodes is not None else config.training.episodes
    clock: Clock = SimClock() if args.fast else WallClock()  # embedded robots too run in real time without --fast
    transport = None
    if args.robot is not None:
        listen, connect = endpoints(config.run, args.robot)
        transport = ZenohTransport(args.robot, clock, prefix=config.run.agents.key_prefix, listen=listen, connect=connect)
    who = args.robot or ", ".join(r.name for r in config.run.robots)
    rule, window = config.training.stop_tolerance, config.training.stop_window
    until = f" (or until settled: the mean actor's {window}-episode average moves < {rule:.0%})" if rule else ""
    print(f"learning on {who}: {total} episodes{until}, into {out}", flush=True)
    try:
        result = learn(config, out, clock=clock, episodes=total, initial=args.initial, resume=args.resume is not None,
                       progress=_progress_line,
                       part=WHOLE if transport is None else Part.agent(args.robot, transport))
    except (KeyboardInterrupt, Terminated) as exc:  # the robots are stopped and the session's records written
        return signalled("learn", exc, f"robots stopped; learning folder {out} (go on with --resume)")
    finally:
        if transport is not None:
            transport.close()
    s = result.summary
    print(f"k_q={s['k_q']:.4f} k_p={s['k_p']:.4f}  cost/LQR {s['cost_over_lqr']:.4f}  "
          f"weight disagreement {s['weight_disagreement']:.2e}  episodes {s['episodes']}{' (settled)' if s['settled'] else ''}")
    print(f"learned actor: {s['learned']} (deploy it with `controller: {s['learned']}`)")
    if result.stopped:
        print(f"p3dx-hil learn: learning stopped: {result.stopped}", file=sys.stderr)
        return 1
    return 0


def _check(config: LearnConfig, args: argparse.Namespace) -> None:
    from p3dx_hil.config.file import ConfigError

    if args.episodes is not None and args.episodes < 1:
        raise ConfigError("--episodes", "", args.episodes, "an integer >= 1")
    if args.fast and not all(r.embedded for r in config.run.robots):
        real = next(r for r in config.run.robots if not r.embedded)
        raise ConfigError(config.source, "robots", f"{real.name} on {real.port}",
                          "only embedded robots with --fast (real robots and simulators run in real time)")
    if args.fast and args.robot is not None:
        raise ConfigError("--fast", "", "--robot", "real time for one agent per laptop (the agents share the wall clock)")
    if args.robot is not None and config.reset == "drive":
        raise ConfigError(config.source, "learning.reset", "drive", "auto or manual with --robot (drive: one process "
                                                                    "drives every robot)")
    if args.resume is not None and args.out is not None:
        raise ConfigError("--resume", "", str(args.resume), "either --resume DIR or --out DIR, not both")


def _progress_line(record: EpisodeRecord, total: int) -> None:
    print(f"episode {record.episode}/{total}: {record.steps} steps, {record.ended}; cost {record.cost:.3f}, "
          f"cost/LQR {record.cost_over_lqr:.4f}, k_q={record.k_q:.3f} k_p={record.k_p:.3f}, "
          f"disagreement {record.disagreement:.1e}", flush=True)
