"""Ctrl-C / SIGTERM to a real `p3dx-hil run` many times with both cores busy: does motion follow the stop?

    python benchmarks/signal_soak.py [--runs 50] [--hogs 2] [--quick]

Each run: two emulated robots in this process behind real TCP sockets, a `p3dx-hil run` process
driving them, a signal once 15 ticks are recorded (SIGINT and SIGTERM in turn), while `--hogs`
busy-loop processes keep the cores loaded. For each robot, from its command log:
- "after the signal": a non-zero VEL/RVEL received after the instant this process sent the signal
  (what tests/test_run_signals.py judged until issue 20): a command written before the signal and
  still in flight counts, though it is not wrong;
- "after the stop": a non-zero VEL/RVEL received after the robot's own stop (VEL 0, RVEL 0, ENABLE 0):
  a safety defect;
- "no stop": the robot never received the stop.
Prints one line a run with an event, the totals, and how long from the signal to the last CLOSE.

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: one run (SIGINT), no hogs; the same lines printed.
"""

from __future__ import annotations

import argparse
import math
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from drivers.clock import WallClock
from drivers.sip import Command
from mock_robot.firmware import Firmware
from mock_robot.settings import RobotSettings
from mock_robot.tcp import TcpRobotServer

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the stop's judges are the tests' (tests/wire.py), shared with test_signals
from wire import STOP, from_the_stop, motion_after_the_stop  # noqa: E402

QUICK = {"runs": 1, "hogs": 0}  # --quick

HOG = "while True: pass"


def one_run(folder: Path, sig: signal.Signals) -> dict[str, int]:
    servers = [TcpRobotServer(Firmware(RobotSettings(name=f"tcp{i}"), WallClock())).start() for i in range(2)]
    try:
        config = yaml.safe_load((ROOT / "p3dx_hil" / "configs" / "two_robot_embedded.yaml").read_text())
        for robot, server in zip(config["robots"], servers, strict=True):
            robot["port"] = server.url
        (folder / "run.yaml").write_text(yaml.safe_dump(config))
        out = folder / "run"
        proc = subprocess.Popen([sys.executable, "-m", "p3dx_hil.cli", "run", str(folder / "run.yaml"), "--out", str(out),
                                 "--no-plot"], cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ticks, deadline = out / "ticks.csv", time.monotonic() + 120
        while not (ticks.exists() and len(ticks.read_text().splitlines()) > 15):
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                raise RuntimeError(f"the run did not start: {proc.communicate()}")
            time.sleep(0.05)
        sent_at = time.monotonic()
        proc.send_signal(sig)
        proc.communicate(timeout=60)
        time.sleep(0.3)  # the robots' readers take the last bytes
        counts = {"after the signal": 0, "after the stop": 0, "no stop": 0}
        closes = [server.firmware.commands(Command.CLOSE, since=sent_at) for server in servers]
        counts["close ms"] = round(1000 * max((c[-1][0] - sent_at if c else math.inf) for c in closes))
        for server in servers:
            fw = server.firmware
            counts["after the signal"] += any(c.command in (Command.VEL, Command.RVEL) and c.arg
                                              for _, c in fw.commands(since=sent_at))
            counts["after the stop"] += bool(motion_after_the_stop(fw))
            counts["no stop"] += from_the_stop(fw)[:len(STOP)] != STOP
        return counts
    finally:
        for server in servers:
            server.stop()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--hogs", type=int, default=2, help="busy-loop processes beside the runs")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(args.hogs)]
    totals = {"after the signal": 0, "after the stop": 0, "no stop": 0}
    close_ms: list[int] = []
    try:
        for n in range(args.runs):
            sig = (signal.SIGINT, signal.SIGTERM)[n % 2]
            with tempfile.TemporaryDirectory() as tmp:
                counts = one_run(Path(tmp), sig)
            close_ms.append(counts.pop("close ms"))
            for key, value in counts.items():
                totals[key] += value > 0
            if any(counts.values()):
                print(f"run {n + 1} ({sig.name}): {counts}", flush=True)
    finally:
        for hog in hogs:
            hog.kill()
    print(f"{args.runs} runs with {args.hogs} CPU hogs: {totals['after the signal']} with motion after the signal, "
          f"{totals['after the stop']} with motion after the stop, {totals['no stop']} with a robot that got no stop; "
          f"signal to the last robot's CLOSE: median {statistics.median(close_ms)} ms, max {max(close_ms)} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
