"""What the LQR benchmark costs as the team grows: the centralised LQR and one shared gain's cost; prints figures.

    python benchmarks/bench_lqr.py [--sizes 2,4,8,16,32,64] [--repeats 3]

For each N: the error system of `ring_scenario(N)`'s formation graph (a ring from 6 robots on, robot 0
pinned: every robot has two neighbours, so `R_g` is uniform) and of a path of N robots (robot 0 pinned: the
ends have one neighbour, so `R_g` is not uniform and a shared gain's cost couples every pair of modes).
Per system: seconds of `ErrorSystem.lqr()` and of `shared_cost(K)` for the initial policy's gain, continuous
and sampled at 0.1 s (the best of `--repeats`, one BLAS thread as `train` runs). Then each `P`'s accuracy: the
residual of its own equation (Riccati, Lyapunov or Stein, on the whole 4N-state system) and its distance from
scipy's solver run on the whole system, both over the largest entry of `P` (two solutions of a Riccati equation
as ill-conditioned as the path's, cond(P) ~ 5e5 at 64 robots, differ by more than either's residual). The growth
exponent is the slope of log seconds over log N, fitted from N = 8 on (below, fixed costs dominate).

`--quick`: the suite's short mode (tests/test_benchmarks.py): N = 2, 4, 8, 16 once; the same lines printed.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_limits

from controllers.evaluation import error_system
from controllers.graph import Array
from controllers.lqr import ErrorSystem, shared_gain
from controllers.scenarios import ring_scenario

DT = 0.1
GAIN = shared_gain(0.5, 1.0)  # the initial policy's
COLUMNS = ("lqr", "lqr 10 Hz", "shared", "shared 10 Hz")


QUICK = {"sizes": "2,4,8,16", "repeats": 1}  # --quick

def path_system(n: int) -> ErrorSystem:
    adjacency = np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1)
    return ErrorSystem.from_graph(adjacency, np.eye(n)[0])


def best_seconds(call: Callable[[], Array], repeats: int) -> tuple[float, Array]:
    times, out = [], np.zeros(0)
    for _ in range(repeats):
        start = time.perf_counter()
        out = call()
        times.append(time.perf_counter() - start)
    return min(times), out


def reference(system: ErrorSystem, column: str) -> Array:
    """scipy on the whole system: what every `P` is checked against."""
    sampled = column.endswith("10 Hz")
    a, b = system.discretised(DT) if sampled else (system.A, system.B)
    if column.startswith("lqr"):
        solve = sla.solve_discrete_are if sampled else sla.solve_continuous_are
        return solve(a, b, system.Q * (DT if sampled else 1.0), system.R * (DT if sampled else 1.0))
    k = system.global_gain(GAIN)
    stage = system.Q + k.T @ system.R @ k
    if sampled:
        return sla.solve_discrete_lyapunov((a - b @ k).T, stage * DT)
    return sla.solve_continuous_lyapunov((a - b @ k).T, -stage)


def residual(system: ErrorSystem, column: str, p: Array) -> float:
    """The largest entry of the equation's residual at `p`, over the largest of `p`."""
    sampled = column.endswith("10 Hz")
    a, b = system.discretised(DT) if sampled else (system.A, system.B)
    q, r = (system.Q * DT, system.R * DT) if sampled else (system.Q, system.R)
    if column.startswith("lqr"):
        if sampled:
            res = a.T @ p @ a - p - a.T @ p @ b @ np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a) + q
        else:
            res = a.T @ p + p @ a - p @ b @ np.linalg.solve(r, b.T @ p) + q
    else:
        k = system.global_gain(GAIN)
        acl, stage = a - b @ k, q + k.T @ r @ k
        res = acl.T @ p @ acl - p + stage if sampled else acl.T @ p + p @ acl + stage
    return float(np.abs(res).max() / np.abs(p).max())


def measure(system: ErrorSystem, repeats: int) -> dict[str, tuple[float, float, float]]:
    calls: dict[str, Callable[[], Array]] = {
        "lqr": lambda: system.lqr()[1], "lqr 10 Hz": lambda: system.lqr(DT)[1],
        "shared": lambda: system.shared_cost(GAIN), "shared 10 Hz": lambda: system.shared_cost(GAIN, DT),
    }
    out = {}
    for column, call in calls.items():
        seconds, p = best_seconds(call, repeats)
        expected = reference(system, column)
        out[column] = seconds, residual(system, column, p), float(np.abs(p - expected).max() / np.abs(expected).max())
    return out


def exponent(sizes: list[int], seconds: list[float]) -> float:
    fit = [(n, s) for n, s in zip(sizes, seconds, strict=True) if n >= 8]
    if len(fit) < 2:
        return float("nan")
    return float(np.polyfit(np.log([n for n, _ in fit]), np.log([s for _, s in fit]), 1)[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="2,4,8,16,32,64")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    builders: dict[str, Callable[[int], ErrorSystem]] = {
        "ring": lambda n: error_system(ring_scenario(n), "formation"), "path": path_system}
    with threadpool_limits(limits=1, user_api="blas"):
        for graph, build in builders.items():
            print(f"{graph}: seconds (best of {args.repeats});  accuracy: residual / distance from scipy on the whole system")
            print(f"{'robots':>6} " + " ".join(f"{c:>12}" for c in COLUMNS) + "  " + " ".join(f"{c:>15}" for c in COLUMNS))
            table: dict[str, list[float]] = {c: [] for c in COLUMNS}
            for n in sizes:
                figures = measure(build(n), args.repeats)
                for c in COLUMNS:
                    table[c].append(figures[c][0])
                print(f"{n:>6} " + " ".join(f"{figures[c][0]:>10.2e} s" for c in COLUMNS) + "  "
                      + " ".join(f"{figures[c][1]:>7.0e}/{figures[c][2]:<7.0e}" for c in COLUMNS), flush=True)
            print(f"{'growth':>6} " + " ".join(f"{'N^' + format(exponent(sizes, table[c]), '.2f'):>12}" for c in COLUMNS))


if __name__ == "__main__":
    main()
