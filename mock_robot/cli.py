"""`p3dx-mock`: start N emulated P3-DX robots on TCP ports or ptys and serve until Ctrl-C.

    p3dx-mock --robots 2 --tcp 127.0.0.1:8101     # robot 1 on 8101, robot 2 on 8102 (port 0: free ones)
    p3dx-mock --robots 2 --pty                    # prints each robot's device path

Each robot's URL (socket://HOST:PORT) or device path is printed alone on its own line, in robot order,
once it is listening. A user error (port in use, bad option) is one line on stderr and exit code 2;
Ctrl-C or SIGTERM exit 0.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from dataclasses import replace

from drivers.errors import P3dxError
from drivers.sip import BAUD_CODES
from mock_robot.faults import Faults
from mock_robot.firmware import Firmware
from mock_robot.pty import PtyRobot
from mock_robot.response import RESPONSE_PROFILES
from mock_robot.settings import RobotSettings, SipTypePolicy
from mock_robot.tcp import Fleet


def _span(text: str) -> tuple[float, float]:
    start, _, end = text.partition(":")
    try:
        return float(start), float(end)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers A:B (seconds, metres or volts), got {text!r}") from None


def _endpoint(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="p3dx-mock", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", type=int, default=1, metavar="N", help="how many robots (default 1)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--tcp", type=_endpoint, default=("127.0.0.1", 8101), metavar="HOST:PORT",
                       help="first robot's address; the next robots take the next ports (default 127.0.0.1:8101)")
    where.add_argument("--pty", action="store_true", help="serve each robot on a pty instead of TCP")
    p.add_argument("--baud", type=int, default=9600, choices=sorted(BAUD_CODES),
                   help="a pty robot's serial rate at power-on (FLASH HostBaud); a host at another rate hears noise")
    p.add_argument("--name", default="MockP3DX", help="robot name base (robots are NAME1, NAME2, ...)")
    p.add_argument("--subclass", default="p3dx", help="p3dx (DistConv 0.485) or p3dx-sh (1.0)")
    p.add_argument("--sip-type", choices=[s.value for s in SipTypePolicy], default=SipTypePolicy.BY_MOTION.value)
    p.add_argument("--sonar", type=int, metavar="MM", default=None, help="every sonar disc reads MM")
    p.add_argument("--encoder-noise", type=float, default=0.0, help="relative std of wheel encoder travel")
    p.add_argument("--slip", type=float, default=0.0, help="relative std of wheel slip")
    p.add_argument("--response", choices=sorted(RESPONSE_PROFILES), default="ideal",
                   help="how the drive answers: ideal (at once) or amrisim (fitted to AMRISim: ~0.2 s, Stage's ramps)")
    p.add_argument("--dead-time", type=float, default=None, metavar="MS",
                   help="override the profile's dead time of a motion command, in ms")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--drop-rate", type=float, default=0.0, help="robot->host byte loss probability")
    p.add_argument("--corrupt-rate", type=float, default=0.0, help="robot->host byte corruption probability")
    p.add_argument("--latency", type=float, default=0.0, metavar="S", help="added latency each way")
    p.add_argument("--stall", type=_span, default=None, metavar="T1:T2", help="no SIPs from T1 to T2 s")
    p.add_argument("--wheel-stall", type=_span, default=None, metavar="T1:T2",
                   help="wheels blocked from T1 to T2 s (the SIP's stall bits set)")
    p.add_argument("--pose-jump", type=_span, default=None, metavar="T:M", help="from T s on, XPOS reads M metres further")
    p.add_argument("--battery-drop", type=_span, default=None, metavar="T:V", help="from T s on, the battery reads V volts")
    p.add_argument("--disconnect-at", type=float, default=None, metavar="T")
    p.add_argument("--disconnect-for", type=float, default=None, metavar="S")
    p.add_argument("--power-loss-at", type=float, default=None, metavar="T")
    p.add_argument("--power-off", type=float, default=1.0, metavar="S")
    p.add_argument("--simulator", action="store_true",
                   help="report CONFIG serial SIM, as AMRISim does: hosts then place the robot (SIM_SET_POSE) "
                        "and read its true pose (SIM_STAT); every robot answers those commands either way")
    p.add_argument("--one-client", action="store_true",
                   help="like AMRISim as shipped: after its first client leaves, a robot's port accepts no other")
    return p


def robots_from(args: argparse.Namespace) -> list[Firmware]:
    if args.robots < 1:
        raise P3dxError(f"--robots must be at least 1, got {args.robots}")
    base = RobotSettings(name=args.name, subclass=args.subclass, sip_type=SipTypePolicy(args.sip_type),
                         sonar_range_mm=args.sonar, encoder_noise=args.encoder_noise, slip=args.slip,
                         seed=args.seed, serial_baud=args.baud)
    response = RESPONSE_PROFILES[args.response]
    if args.dead_time is not None:
        if args.dead_time < 0:
            raise P3dxError(f"--dead-time must be >= 0 ms, got {args.dead_time:g}")
        response = response.with_dead_time(args.dead_time)
    base = replace(base, response=response)
    _ = base.params  # refuses an unknown subclass before anything listens
    faults = Faults(drop_rate=args.drop_rate, corrupt_rate=args.corrupt_rate, latency_s=args.latency,
                    wheel_stall=args.wheel_stall, pose_jump=args.pose_jump, battery_drop=args.battery_drop,
                    sip_stall=args.stall, disconnect_at=args.disconnect_at, disconnect_for=args.disconnect_for,
                    power_loss_at=args.power_loss_at, power_off_s=args.power_off, one_client=args.one_client)
    robots = [base.numbered(i + 1) for i in range(args.robots)]
    if args.simulator:  # numbered() makes serials unique; a simulator's serial is "SIM" for every robot
        robots = [replace(r, serial="SIM") for r in robots]
    return [Firmware(r, faults=faults) for r in robots]


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        robots = robots_from(args)
        if args.pty:
            ptys = [PtyRobot(fw).start() for fw in robots]

            def shutdown() -> None:
                for p in ptys:
                    p.stop()

            lines = [p.path for p in ptys]
        else:
            fleet = Fleet(robots, *args.tcp).start()
            shutdown = fleet.stop
            lines = fleet.urls
    except P3dxError as exc:
        print(f"p3dx-mock: {exc}", file=sys.stderr)
        return 2
    print("\n".join(lines), flush=True)
    try:
        while not stop.wait(0.2):
            pass
    finally:
        shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
