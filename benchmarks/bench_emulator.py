"""How many emulated robots one process serves at 10 Hz with SIPs on time (wall clock, real TCP).

For each fleet size N: N robots on free loopback ports, served by one emulator process (one thread: the
wall ticker, the SIP timers' and the sockets' event loop); a separate client process connects to all
of them with ARIA's handshake, drains every socket and sends VEL and PULSE every 500 ms as ARIA does.
SIP lateness = when the SIP was written minus its 100 ms slot, measured inside the firmware.

    python benchmarks/bench_emulator.py [--sizes 10,25,50,100,150,200,300] [--seconds 5] [--quick]

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: 5 robots for 1 s; the same lines printed.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import selectors
import socket
import time

import numpy as np

from drivers.clock import WallClock
from drivers.sip import Command, encode_command
from mock_robot import Firmware, RobotSettings
from mock_robot.tcp import Fleet

QUICK = {"sizes": "5", "seconds": 1.0}  # --quick

ON_TIME_S = 0.010  # a SIP more than 10 ms after its slot counts as late (ARIA waits up to 2 cycles)


def client(ports: list[int], seconds: float, ready: mp.synchronize.Event) -> None:
    """Connect, handshake, OPEN, ENABLE, then drain and keep alive like ARIA until `seconds` pass."""
    sel = selectors.DefaultSelector()
    socks = []
    for port in ports:
        s = socket.create_connection(("127.0.0.1", port))
        for n in (0, 1, 2):
            s.sendall(encode_command(n))
            time.sleep(0.002)
        s.sendall(encode_command(Command.OPEN, 1) + encode_command(Command.ENABLE, 1))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ)
        socks.append(s)
    ready.set()
    end = time.monotonic() + seconds
    next_keepalive = 0.0
    while (now := time.monotonic()) < end:
        if now >= next_keepalive:
            for s in socks:
                try:
                    s.sendall(encode_command(Command.VEL, 200) + encode_command(Command.PULSE))
                except BlockingIOError:
                    pass
            next_keepalive = now + 0.5
        for key, _ in sel.select(timeout=0.05):
            try:
                key.fileobj.recv(65536)  # type: ignore[union-attr]
            except BlockingIOError:
                pass
    for s in socks:
        s.close()


def measure(n: int, seconds: float) -> dict[str, float]:
    clock = WallClock()
    robots = [Firmware(RobotSettings().numbered(i + 1), clock) for i in range(n)]
    with Fleet(robots) as fleet:
        ready = mp.Event()
        proc = mp.Process(target=client, args=(fleet.ports, seconds + 1.0, ready))
        proc.start()
        ready.wait(60)
        time.sleep(1.0)  # warm-up: handshakes done, every robot streaming
        for fw in robots:
            fw.sip_lateness.clear()
        cpu0, t0 = time.process_time(), time.monotonic()
        time.sleep(seconds)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - t0
        late = np.concatenate([np.fromiter(fw.sip_lateness, float) for fw in robots])
        proc.join()
    expected = n * seconds * 10
    return {
        "n": n,
        "sips": late.size,
        "sip_rate": late.size / expected,
        "p50_ms": float(np.percentile(late, 50) * 1e3),
        "p99_ms": float(np.percentile(late, 99) * 1e3),
        "max_ms": float(late.max() * 1e3),
        "on_time": float(np.mean(late <= ON_TIME_S)),
        "cpu": cpu / wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="10,25,50,100,150,200,300")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    print(f"emulator process {os.getpid()}, {os.cpu_count()} cores, {args.seconds:.0f} s per size, "
          f"on time = within {ON_TIME_S * 1e3:.0f} ms of the slot")
    print(f"{'robots':>6} {'SIPs':>7} {'rate':>6} {'p50 ms':>7} {'p99 ms':>7} {'max ms':>7} {'on time':>8} {'CPU':>5}")
    best = 0
    for n in (int(x) for x in args.sizes.split(",")):
        r = measure(n, args.seconds)
        print(f"{n:>6} {r['sips']:>7} {r['sip_rate']:>6.1%} {r['p50_ms']:>7.2f} {r['p99_ms']:>7.2f} "
              f"{r['max_ms']:>7.2f} {r['on_time']:>8.2%} {r['cpu']:>5.0%}", flush=True)
        if r["on_time"] == 1.0 and r["sip_rate"] > 0.98:
            best = n
    print(f"largest fleet with every SIP on time: {best} robots")


if __name__ == "__main__":
    main()
