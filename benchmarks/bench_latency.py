"""The formation on robots that answer late: a sweep of the emulator's dead time, learned vs LQR.

    python benchmarks/bench_latency.py [--scenario two|four|both] [--dead-times 0,100,200,300] [--steps N] [--quick]

Each case is a whole `p3dx-hil run --fast`: the shipped config's embedded emulators in lock-step, their
response profile `ideal` with the dead time swept (and once the fitted `amrisim` profile), the learned
actor and the centralised LQR gain deployed the same way (each robot's dead time identified online).
Prints, after the config's settle step: the separation error RMS and max (cm, the recorder's worst
neighbour pair per tick), the heading from the path (max, deg), and the dead time each run identified.
First, in a second, the same sweep on the unicycle model (`simulate_deployment`, CONFIG ramps): the
loop closed on the measured velocity, as the project deployed it before, beside the planned one.

`--steps N`: each run N ticks instead of the config's. `--quick`: the suite's short mode (tests/test_benchmarks.py),
a few seconds: two robots, 100 ms, 250 steps; the same lines printed.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

from controllers.deployment import DEFAULT_LOOKAHEAD, SETTLE_STEP, CentralisedPolicy, FormationController, simulate_deployment
from controllers.evaluation import error_system
from controllers.formation import Formation
from controllers.latency import Accelerations
from controllers.pretrained import load_pretrained
from drivers.clock import SimClock
from p3dx_hil.compose.runner import build_controller, run_experiment
from p3dx_hil.config.run import load_run_config

QUICK = {"scenario": "two", "dead_times": "100", "steps": 250}  # --quick

CONFIGS = {"two": "p3dx_hil/configs/two_robot_embedded.yaml", "four": "configs/run/four_robot_sim.yaml"}


def lqr_controller(config):
    """The centralised LQR gain of the config's scenario, deployed as the learned policy is."""
    scenario = load_pretrained(config.controller).scenario
    formation = Formation(offsets=tuple(tuple(r.offset) for r in config.robots),
                          pinning=tuple(1.0 if r.pinned else 0.0 for r in config.robots),
                          comm_range=scenario.formation.comm_range)
    gain = error_system(scenario, "formation").lqr(config.dt)[0]
    return FormationController(formation, scenario.reference(), CentralisedPolicy(gain), config.look_ahead, config.dt)


def one_run(config, controller) -> dict:
    with TemporaryDirectory() as out:
        result, _ = run_experiment(config, clock=SimClock(), run_dir=Path(out), controller=controller)
    return result.summary


def model_sweep(dead_times: list[float]) -> None:
    """The 2-robot run on unicycles that answer late: measured-velocity loop vs the planned deployment."""
    actor = load_pretrained("two_robot_1m")
    sc = actor.scenario
    starts = np.array([[0.0, 0.0, 0.0], [-1.0, -1.5, 0.0]])
    print("two robots on the unicycle model (after step 200: RMS / max cm, heading max deg):")
    for label, planned in (("measured velocity", False), ("planned (this)", True)):
        cells = []
        for dead in dead_times:
            controller = FormationController(sc.formation, sc.reference(), actor.policy(), DEFAULT_LOOKAHEAD)
            r = simulate_deployment(controller, starts, dead_time=dead, accelerations=Accelerations(),
                                    planned=dead if planned else None)
            _, p0, _ = sc.reference().at(r.times)
            heading = np.degrees(np.abs((r.poses[:, :, 2] - np.arctan2(p0[:, 1], p0[:, 0])[:, None] + np.pi)
                                        % (2 * np.pi) - np.pi)[SETTLE_STEP:]).max()
            spacing = r.phases["after_settle"]
            cells.append(f"{1000 * dead:.0f} ms {100 * spacing.rms:5.2f} / {100 * spacing.max:5.2f} / {heading:4.1f}")
        print(f"  {label:18s} " + "   ".join(cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", choices=["two", "four", "both"], default="both")
    parser.add_argument("--dead-times", default="0,100,200,300", help="ms, comma-separated")
    parser.add_argument("--steps", type=int, help="ticks of each run (default: the config's)")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    model_sweep([int(ms) / 1000.0 for ms in args.dead_times.split(",")])
    root = Path(__file__).resolve().parent.parent
    for name in (["two", "four"] if args.scenario == "both" else [args.scenario]):
        base = load_run_config(root / CONFIGS[name])
        base = replace(base, steps=args.steps or base.steps)
        settle = base.settle_step
        print(f"{name} robots ({CONFIGS[name]}, {base.steps} steps, look-ahead {base.look_ahead} m), after step {settle}:")
        print(f"  {'emulator':16s} {'policy':8s} {'RMS cm':>7s} {'max cm':>7s} {'heading':>8s}  dead time identified")
        cases = [("ideal", int(ms)) for ms in args.dead_times.split(",")] + [("amrisim", None)]
        for response, ms in cases:
            config = replace(base, emulator=replace(base.emulator, response=response, dead_time_ms=ms))
            for policy in ("learned", "lqr"):
                controller = build_controller(config)[0] if policy == "learned" else lqr_controller(config)
                s = one_run(config, controller)
                spacing = s["separation_error"][f"after_step_{settle}"]
                heading = s["heading_from_path"][f"after_step_{settle}"]
                dead = ", ".join(f"{1000 * link['dead_time_s']:.0f}" for link in s["links"].values())
                label = f"{response} {ms} ms" if ms is not None else response
                print(f"  {label:16s} {policy:8s} {100 * spacing['rms_m']:7.2f} {100 * spacing['max_m']:7.2f} "
                      f"{heading['max_deg']:7.1f}°  {dead} ms  ({s['stop_reason']})", flush=True)


if __name__ == "__main__":
    main()
