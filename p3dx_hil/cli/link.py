"""`p3dx-hil probe`, `drive` and `ports`: one robot, one link, by hand.

probe: connect, print identity, CONFIG summary, pose, battery and the measured SIP rate, close.
drive: hold (v, omega) for some seconds through THE clamp, print the pose every 0.5 s, always stop
and close (Ctrl-C, SIGTERM and SIGHUP included). ports: the serial ports, stable /dev/serial/by-id names
first, with a note when the user may not open them.
"""

from __future__ import annotations

import argparse
import grp
import math
import os
from pathlib import Path

from serial.tools import list_ports

from drivers.clock import WallClock
from drivers.errors import InputError, LinkFault
from drivers.health import RATE_WINDOW_S
from drivers.robot import AUTO_BAUD, V_LIMIT, W_LIMIT, P3dx, Sample, clamp_velocity
from drivers.sip import BAUD_CODES
from p3dx_hil.cli import signalled
from p3dx_hil.core.signals import Terminated

BY_ID_DIR = Path("/dev/serial/by-id")
PRINT_EVERY_S = 0.5
COMMAND_EVERY_S = 0.1


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    if name in ("probe", "drive"):
        parser.add_argument("url", help="/dev/ttyUSB0, a /dev/serial/by-id path, a pty, socket://HOST:PORT")
        parser.add_argument("--baud", type=_baud, default=AUTO_BAUD if name == "probe" else 9600,
                            metavar="{auto," + ",".join(map(str, sorted(BAUD_CODES))) + "}",
                            help="host baud rate; auto tries each (default: auto for probe, 9600 for drive)")
        parser.add_argument("--hostbaud", action=argparse.BooleanOptionalAction, default=True,
                            help="switch a serial link to 38400 after CONFIG (default: on, as ARIA does)")
    if name == "drive":
        parser.add_argument("--v", type=float, required=True, help=f"m/s, clamped to +-{V_LIMIT}")
        parser.add_argument("--omega", type=float, default=0.0, help=f"rad/s, clamped to +-{W_LIMIT}")
        parser.add_argument("--seconds", type=float, required=True, help="how long to drive")


def _baud(text: str) -> int | str:
    if text == AUTO_BAUD:
        return text
    if not text.isdigit() or int(text) not in BAUD_CODES:
        raise argparse.ArgumentTypeError(f"{text!r} is not auto or one of {', '.join(map(str, sorted(BAUD_CODES)))}")
    return int(text)


def main(args: argparse.Namespace) -> int:
    return {"probe": probe, "drive": drive, "ports": ports}[args.command](args)


def _pose(sample: Sample) -> str:
    o = sample.odometry
    return (f"x {o.x:+.3f} m  y {o.y:+.3f} m  theta {math.degrees(o.theta):+6.1f} deg  "
            f"v {o.v:+.3f} m/s  omega {o.omega:+.3f} rad/s")


def probe(args: argparse.Namespace) -> int:
    clock = WallClock()
    with P3dx(args.url, baud=args.baud, clock=clock, hostbaud=args.hostbaud, place=False) as robot:
        first = robot.wait_sample()
        clock.sleep(RATE_WINDOW_S)
        last = robot.wait_sample()
        span = clock.now() - first.received_at  # a window ending now: SIPs that stopped count against it
        if robot.stale:
            raise LinkFault(f"{args.url}: SIPs stopped: none for {clock.now() - last.received_at:.1f} s "
                            f"(stale after {robot.stale_after:g} s; {last.seq - first.seq} in the last {span:.1f} s)")
        identity, config, health = robot.identity, robot.config, robot.health
        assert identity is not None
        rate = (last.seq - first.seq) / span if span > 0 else 0.0
        print(f"robot     {identity.name} (class {identity.robot_class}, subclass {identity.subclass}) on {args.url}")
        if config is None:
            print("config    no CONFIG packet (optional; using the parameter defaults)")
        else:
            print(
                f"config    serial {config.serial or '-'}, firmware {config.firmware_version or '-'}, "
                f"SIP cycle {config.sip_cycle_ms} ms, watchdog {config.watchdog_ms} ms, "
                f"max {config.trans_vel_max} mm/s and {config.rot_vel_max} deg/s, "
                f"baud switch {'yes' if config.reset_baud == 2 else 'no'}"
            )
        print(f"link      {robot.baud} baud")
        print(f"pose      {_pose(last)}")
        if robot.simulator:
            truth = robot.truth
            where = "no SIMSTAT yet" if truth is None else (
                f"true pose x {truth.x:+.3f} m  y {truth.y:+.3f} m  theta {math.degrees(truth.theta):+6.1f} deg")
            print(f"simulator {where} (AMRISim serves one client per robot per run: restart it before `run`)")
        motors = "enabled" if last.sip.motors_enabled else "disabled"
        print(f"battery   {last.sip.battery_volts:.1f} V, motors {motors}")
        print(
            f"sip rate  {rate:.1f} Hz over {span:.1f} s ({health.checksum_errors} checksum errors, "
            f"{health.dropped_bytes} dropped bytes)"
        )
    return 0


def drive(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise InputError(f"--seconds {args.seconds} must be a positive number")
    v, omega = clamp_velocity(args.v, args.omega)
    if (v, omega) != (args.v, args.omega):
        print(f"clamped   (v, omega) = ({args.v}, {args.omega}) to ({v}, {omega})")
    clock = WallClock()
    try:
        # a signal (the CLI's guard makes it an exception) leaves through the driver's close: VEL 0 ... CLOSE
        with P3dx(args.url, baud=args.baud, clock=clock, hostbaud=args.hostbaud, place=False) as robot:
            robot.wait_sample()
            start = clock.now()
            next_print = start
            while (now := clock.now()) - start < args.seconds:
                sent = robot.set_velocity(v, omega)
                if robot.stale:
                    raise LinkFault(f"{args.url}: no SIP for {robot.stale_after:g} s while driving; stopped")
                if now >= next_print:
                    sample = robot.latest
                    assert sample is not None
                    print(f"t {now - start:5.1f} s  {_pose(sample)}  (sent {sent[0]:+.3f} m/s, {sent[1]:+.3f} rad/s)")
                    next_print += PRINT_EVERY_S
                clock.sleep(COMMAND_EVERY_S)
            robot.stop()
            clock.sleep(3 * COMMAND_EVERY_S)  # a few SIP cycles: the pose after the stop
            print(f"stopped   {_pose(robot.wait_sample())}")
    except (KeyboardInterrupt, Terminated) as exc:  # the driver's close (VEL 0 ... CLOSE) went out on the way
        return signalled("drive", exc, f"robot stopped on {args.url}")
    return 0


def _by_id_names() -> dict[str, str]:
    """Real device path -> its stable /dev/serial/by-id name."""
    if not BY_ID_DIR.is_dir():
        return {}
    return {os.path.realpath(p): str(p) for p in sorted(BY_ID_DIR.iterdir())}


def _permission_note(device: str) -> str:
    if os.access(device, os.R_OK | os.W_OK):
        return ""
    try:
        dialout = grp.getgrnam("dialout")
        in_group = dialout.gr_gid in os.getgroups()
    except KeyError:
        in_group = False
    if in_group:
        return "  [no permission; you are in 'dialout': log out and in again]"
    return "  [no permission: sudo usermod -aG dialout $USER, then log out and in]"


def ports(args: argparse.Namespace) -> int:
    by_id = _by_id_names()
    found = sorted(list_ports.comports(), key=lambda p: (os.path.realpath(p.device) not in by_id, p.device))
    if not found:
        print("no serial ports found (is the USB-serial adapter plugged in?)")
        return 0
    for port in found:
        stable = by_id.get(os.path.realpath(port.device))
        name = f"{stable} -> {port.device}" if stable else port.device
        print(f"{name}  {port.description or '-'}  {port.hwid or '-'}{_permission_note(port.device)}")
    return 0
