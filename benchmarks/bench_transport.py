"""Agent message latency over Zenoh on loopback: publish on one agent's session, see it on the other's.

    python benchmarks/bench_transport.py [--messages 2000] [--rate 100] [--quick]

Both sessions live in this process (peer mode, explicit tcp endpoints on 127.0.0.1, no scouting), so
one monotonic clock times each message from `publish` to its arrival in the other agent's inbox.
Prints p50, p99 and max latency, and messages lost. Needs `pip install -e '.[zenoh]'`.

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: 50 messages; the same lines printed.
"""

from __future__ import annotations

import argparse
import socket
import time

import numpy as np

from drivers.clock import WallClock
from p3dx_hil.agents.transport import AgentMessage, ZenohTransport

QUICK = {"messages": 50}  # --quick


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=2000)
    parser.add_argument("--rate", type=float, default=100.0, help="messages per second")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    clock = WallClock()
    a_end, b_end = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    prefix = f"p3dx/bench{free_port()}"
    a = ZenohTransport("r0", clock, prefix=prefix, listen=[a_end], connect=[b_end])
    b = ZenohTransport("r1", clock, prefix=prefix, listen=[b_end], connect=[a_end])
    try:
        deadline = time.monotonic() + 10.0
        while "r0" not in b.latest():  # until the sessions have met
            a.publish(AgentMessage("r0", 0, 0.0, (0.0,) * 5))
            assert time.monotonic() < deadline, "the two sessions did not connect"
            time.sleep(0.05)
        sent: dict[int, float] = {}
        latencies, seen = [], 0
        for seq in range(1, args.messages + 1):
            sent[seq] = clock.now()
            a.publish(AgentMessage("r0", seq, seq / args.rate, (float(seq),) * 5, policy="bench"))
            end = time.monotonic() + 1.0 / args.rate
            while time.monotonic() < end:
                got = b.latest()["r0"]
                if got.message.seq > seen:
                    seen = got.message.seq
                    latencies.append(got.at - sent[seen])
                time.sleep(0.0002)
        ms = np.array(latencies) * 1e3
        print(f"Zenoh loopback, {args.messages} messages at {args.rate:g} Hz: latency p50 {np.percentile(ms, 50):.3f} ms, "
              f"p99 {np.percentile(ms, 99):.3f} ms, max {ms.max():.3f} ms; {args.messages - len(ms)} not seen "
              f"(superseded or lost), {b.bad_messages} malformed")
    finally:
        a.close()
        b.close()


if __name__ == "__main__":
    main()
