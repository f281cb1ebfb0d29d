"""Driver figures: SIP stream throughput, and time from `set_velocity` to bytes handed to the link.

    python benchmarks/bench_driver.py [--sips 20000] [--commands 5000] [--rounds 5] [--quick]

1. A recorded-style stream of standard SIPs (MobileSim-like: 16 sonar readings and the optional
   tail) with a CONFIG packet and some line noise, fed in serial-sized and TCP-sized chunks through
   `PacketReader`, then `decode_sip`, then `OdometryTracker.update` (the reader thread's path).
   Framing + decode is also timed against `plain_decode` below, a hand-written framer with one
   precompiled `struct` per packet layout (for comparison only: the codec stays declarative).
2. `P3dx.set_velocity` against the emulator, in-process (`p3dxsim://`) and over TCP with the reader
   thread running: nanoseconds from the call to the moment `write()` is entered, p50 and p99.

`--quick`: the suite's short mode (tests/test_benchmarks.py), a few seconds: 2000 SIPs, 500 commands, one round.
"""

from __future__ import annotations

import argparse
import math
import statistics
import struct
import time
from collections.abc import Callable, Iterator

from drivers.clock import SimClock
from drivers.odometry import OdometryTracker
from drivers.params import P3DX
from drivers.robot import P3dx
from drivers.sip import ConfigPacket, PacketReader, StandardSip, decode_sip, encode_config, encode_sip
from mock_robot import Firmware, RobotSettings, inprocess
from mock_robot.tcp import TcpRobotServer

QUICK = {"sips": 2000, "commands": 500, "rounds": 1}  # --quick


def recorded_stream(n: int, junk: bytes = b"\x00") -> bytes:
    """n SIPs of a robot driving a circle, a CONFIG packet up front, `junk` every 50 SIPs."""
    out = bytearray(encode_config(ConfigPacket(serial="SIM", name="bench")))
    for i in range(n):
        th = 0.002 * i
        sip = StandardSip(
            moving=True, xpos=int(2000 * math.cos(th)) & 0xFFFF, ypos=int(2000 * math.sin(th)) & 0xFFFF,
            thpos=int(th / P3DX.angle_conv_rad) % 4096 - 2048, lvel=180, rvel=220, battery=125, flags=0x1F,
            sonars=tuple((d, 1000 + d * 50 + i % 7) for d in range(16)),
            grip_state=0, anport=0, analog=0, digin=0xFF, digout=0xFF, battery_x10=125, charge_state=0,
            rotvel_x10=70, fault_flags=0, latvel=0, temperature=-127, soc=0,
        )
        out += encode_sip(sip)
        if i % 50 == 49:
            out += junk
    return bytes(out)


def chunks(data: bytes, size: int) -> list[bytes]:
    return [data[i : i + size] for i in range(0, len(data), size)]


# the stream's SIP layout, written out by hand: head, sonar count, 16 x (disc, range), tail through SoC
_PLAIN_SIP = struct.Struct("<HHhhhBHhHBB" + "BH" * 16 + "BBBBBHBhHhbb")


def plain_decode(parts: list[bytes]) -> Iterator[tuple[int, tuple[int, ...] | bytes]]:
    """The floor to compare with: find FA FB, check count and checksum, one struct.unpack per SIP."""
    buf = bytearray()
    for part in parts:
        buf += part
        pos, n = 0, len(buf)
        while True:
            start = buf.find(b"\xfa\xfb", pos)
            if start < 0 or start + 3 > n:
                break
            count = buf[start + 2]
            if not 3 <= count <= 249:
                pos = start + 1
                continue
            end = start + 3 + count
            if end > n:
                pos = start
                break
            body = buf[start + 3 : end - 2]
            m = len(body) & ~1
            ck = (sum(body[0:m:2]) << 8) + sum(body[1:m:2]) & 0xFFFF
            if len(body) & 1:
                ck ^= body[-1]
            if ck != (buf[end - 2] << 8 | buf[end - 1]):
                pos = start + 1
                continue
            pos = end
            if body[0] in (0x32, 0x33) and len(body) - 1 == _PLAIN_SIP.size:
                yield body[0], _PLAIN_SIP.unpack_from(body, 1)
            else:
                yield body[0], bytes(body[1:])
        del buf[:pos]


def bench_plain(stream: bytes, size: int) -> float:
    parts = chunks(stream, size)
    packets = 0
    start = time.process_time()
    for _ in plain_decode(parts):
        packets += 1
    return packets / (time.process_time() - start)


def bench_stream(stream: bytes, size: int, decode: bool, odometry: bool) -> float:
    """Packets per CPU second through the framer (and the decoder, and the odometry). CPU time, so the
    figure leaves out the time other processes held the core."""
    parts = chunks(stream, size)
    reader, tracker = PacketReader(), OdometryTracker(P3DX)
    packets = 0
    start = time.process_time()
    for part in parts:
        for packet in reader.feed(part):
            packets += 1
            if decode and packet.id in (0x32, 0x33):
                sip = decode_sip(packet)
                if odometry:
                    tracker.update(sip)
    return packets / (time.process_time() - start)


def best(rounds: Callable[[], tuple[float, ...]], times: int = 5) -> tuple[float, ...]:
    """Each figure's best of `times` rounds, the figures of one round taken in turn (so a busy spell of the
    machine slows all of them, not one): the figures least disturbed by whatever else it runs."""
    runs = [rounds() for _ in range(times)]
    return tuple(max(figures) for figures in zip(*runs, strict=True))


def timed_writes(robot: P3dx) -> list[int]:
    """Wrap the robot's link so each write records perf_counter_ns on entry."""
    stamps: list[int] = []
    link = robot._link.port if robot._link is not None else None
    assert link is not None
    real_write: Callable[[bytes], int | None] = link.write

    def write(data: bytes) -> int | None:
        stamps.append(time.perf_counter_ns())
        return real_write(data)

    link.write = write  # type: ignore[method-assign]
    return stamps


def command_latency(robot: P3dx, poll: Callable[[], None], n: int) -> tuple[float, float]:
    stamps = timed_writes(robot)
    lat: list[int] = []
    for i in range(n):
        before = len(stamps)
        t0 = time.perf_counter_ns()
        robot.set_velocity(0.3 * math.sin(i / 50), 0.3 * math.cos(i / 50))
        lat.append(stamps[before] - t0)
        if i % 10 == 9:
            poll()
    q = statistics.quantiles(lat, n=100)
    return q[49] / 1000.0, q[98] / 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sips", type=int, default=20_000, help="SIPs in the stream")
    parser.add_argument("--commands", type=int, default=5_000, help="set_velocity calls per link")
    parser.add_argument("--rounds", type=int, default=5, help="each stream figure the best of this many")
    parser.add_argument("--quick", action="store_true", help="the suite's short mode: " + str(QUICK))
    args = parser.parse_args()
    if args.quick:  # its sizes, but for any given
        parser.set_defaults(**QUICK)
        args = parser.parse_args()
    stream = recorded_stream(args.sips)
    print(f"SIP stream: {args.sips} SIPs, {len(stream)} bytes ({len(stream) / args.sips:.0f} bytes/SIP with 16 sonar readings)")
    for size, what in ((64, "64-byte chunks (serial)"), (4096, "4096-byte chunks (TCP)")):
        framed, decoded, full, plain = best(
            lambda size=size: (bench_stream(stream, size, decode=False, odometry=False),
                               bench_stream(stream, size, decode=True, odometry=False),
                               bench_stream(stream, size, decode=True, odometry=True),
                               bench_plain(stream, size)), args.rounds)
        print(f"  {what:26s} PacketReader {framed:9.0f} pkt/s | + decode_sip {decoded:8.0f} pkt/s"
              f" | + odometry {full:8.0f} pkt/s")
        print(f"  {'':26s} plain struct decoder {plain:9.0f} pkt/s: framing {framed / plain:.2f} of it,"
              f" framing + decode {decoded / plain:.2f}")
    noisy = recorded_stream(args.sips, junk=b"\xfa\xfb\xf9")  # a header-shaped burst (count 249) every 50 SIPs
    for size, what in ((64, "64-byte chunks (serial)"), (4096, "4096-byte chunks (TCP)")):
        (framed,) = best(lambda size=size: (bench_stream(noisy, size, decode=False, odometry=False),), args.rounds)
        print(f"  {what:26s} PacketReader {framed:9.0f} pkt/s with FA FB F9 every 50 SIPs")

    clock = SimClock()
    firmware = Firmware(RobotSettings(name="bench"), clock)
    url = inprocess.register("bench", firmware)
    robot = P3dx(url, clock=clock, threaded=False, command_timeout=None)
    robot.connect()

    def step() -> None:
        clock.sleep(0.1)
        robot.poll()

    p50, p99 = command_latency(robot, step, args.commands)
    robot.close()
    inprocess.unregister("bench")
    print(f"set_velocity -> write(), in-process lock-step: p50 {p50:6.1f} us  p99 {p99:6.1f} us  ({args.commands} calls)")

    with TcpRobotServer(Firmware(RobotSettings(name="bench-tcp"))) as server, P3dx(server.url) as robot:
        robot.wait_sample()
        p50, p99 = command_latency(robot, lambda: None, args.commands)
    print(f"set_velocity -> write(), TCP + reader thread:  p50 {p50:6.1f} us  p99 {p99:6.1f} us  ({args.commands} calls)")


if __name__ == "__main__":
    main()
