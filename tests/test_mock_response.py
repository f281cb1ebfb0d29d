"""The emulator's response model: dead time, SIP-cycle latching, Stage's ramps, STOP at once."""

from __future__ import annotations

import socket

import pytest

from drivers.clock import WallClock
from drivers.sip import Command, PacketReader, decode_sip, encode_command
from mock_robot import Firmware, RobotSettings
from mock_robot.response import RESPONSE_PROFILES, Response, with_dead_time
from mock_robot.tcp import TcpRobotServer
from wire import ARIA_DRIVE, ARIA_OPEN, ARIA_SYNC, sim_robot

AMRISIM = RESPONSE_PROFILES["amrisim"]


def connected(response: Response):
    r = sim_robot(RobotSettings(response=response))
    r.connect()  # OPEN at t = 0: SIP slots at 0.1, 0.2, ...
    return r


def sip_speeds(r, count: int) -> list[tuple[float, float]]:
    """(v mm/s, omega deg/s) of the next `count` SIPs, PULSEing as a live host does."""
    r.sent.take()
    out: list[tuple[float, float]] = []
    while len(out) < count:
        r.command(Command.PULSE)
        r.clock.advance(0.01)
        out += [(round((s.lvel + s.rvel) / 2), s.rotvel_x10 / 10) for s in map(decode_sip, r.sent.take())]
    return out[:count]


def test_amrisim_answers_at_the_second_sip_after_the_command_then_ramps():
    """As recorded: VEL 200 6 ms before a SIP; that SIP and the next show 0, then +30 mm/s per SIP."""
    r = connected(AMRISIM)
    r.clock.advance(0.294)
    r.command(Command.VEL, 200)
    v = [s[0] for s in sip_speeds(r, 9)]  # the SIPs of slots 0.3 ... 1.1
    assert v == [0, 0, 30, 60, 90, 120, 150, 180, 200]


@pytest.mark.parametrize("phase", [0.001, 0.05, 0.099])
def test_on_cycle_latching_makes_the_lag_the_same_number_of_sips_at_any_phase(phase):
    r = connected(AMRISIM)
    r.clock.advance(0.2 + phase)
    r.command(Command.RVEL, 17)
    w = [s[1] for s in sip_speeds(r, 5)]  # slots 0.3 ... 0.7
    assert w == [0, 0, 10, 17, 17]


def test_ideal_answers_at_once():
    r = connected(RESPONSE_PROFILES["ideal"])
    r.clock.advance(0.294)
    r.command(Command.VEL, 200)
    assert [s[0] for s in sip_speeds(r, 2)][:2] == [2, 32]


def test_dead_time_without_cycle_latching_is_exact():
    r = connected(Response(dead_time_ms=50))
    r.clock.advance(0.01)
    r.command(Command.VEL, 300)
    assert r.firmware.next_deadline() == pytest.approx(0.06)  # the setpoint is due before the SIP at 0.1
    r.clock.advance(0.049)
    assert r.firmware.velocity == (0.0, 0.0)
    r.clock.advance(0.101)  # 0.1 s after it took effect, at 300 mm/s^2
    assert r.firmware.velocity[0] == pytest.approx(30.0)


def test_stop_acts_at_once_and_drops_setpoints_still_pending():
    r = connected(AMRISIM)
    r.command(Command.VEL, 300)
    r.run(2.0, pulse=True)
    r.command(Command.VEL, 500)  # pending ...
    r.command(Command.STOP)  # ... and superseded: the robot stops and stays stopped
    v_stop = r.firmware.velocity[0]
    r.clock.advance(0.05)
    assert r.firmware.velocity[0] == pytest.approx(v_stop - 600 * 0.05)  # AMRISim decelerates at 600
    r.run(1.0, pulse=True)
    assert r.firmware.velocity == (0.0, 0.0)


def test_amrisim_decelerates_faster_than_its_config_says():
    r = connected(AMRISIM)
    r.command(Command.CONFIG)
    assert r.firmware.limits.trans_decel == 300  # what CONFIG reports (ARIA pushes it back)
    r.command(Command.VEL, 200)
    r.run(1.5, pulse=True)
    r.clock.advance(0.05)
    r.command(Command.VEL, 0)
    v = [s[0] for s in sip_speeds(r, 6)]
    assert v == [200, 200, 140, 80, 20, 0]


@pytest.mark.parametrize(("before", "after", "expected"), [
    (15, -8, [-8, -8]),  # forward to backward: at once (Stage caps at the target)
    (-16, 14, [14, 14]),  # |14| within 2.9 deg/s of |16|: at once
    (-8, 16, [2, 12, 16]),  # backward to forward: the deceleration ramp, 10 per SIP, all the way
    (3, -9, [-9, -9]),
])
def test_stage_rotation_law_while_driving(before, after, expected):
    r = connected(AMRISIM)
    r.command(Command.VEL, 100)
    r.command(Command.RVEL, before)
    r.run(2.0, pulse=True)
    r.sent.take()
    r.clock.advance(0.05)
    r.command(Command.RVEL, after)
    w = [s[1] for s in sip_speeds(r, 5)]  # the 2nd shows the change
    assert w[:2] == [before, before] and w[2:2 + len(expected)] == expected


def test_with_dead_time_keeps_the_drive():
    slow = with_dead_time(250)
    assert slow.dead_time_ms == 250 and slow.on_cycle and slow.trans_decel == 600
    assert RESPONSE_PROFILES["ideal"].with_dead_time(40) == Response(dead_time_ms=40)
    with pytest.raises(ValueError):
        with_dead_time(-1)


def test_wall_clock_latches_on_the_cycle_too():
    """On the wall ticker the lag is the same two SIPs (counted, not timed)."""
    fw = Firmware(RobotSettings(response=AMRISIM), WallClock())
    with TcpRobotServer(fw) as server, socket.create_connection(("127.0.0.1", server.port), timeout=5) as sock:
        reader = PacketReader()
        packets: list = []

        def read_until(n: int) -> None:
            while len(packets) < n:
                packets.extend(reader.feed(sock.recv(4096)))

        for i, (_, data) in enumerate(ARIA_SYNC):
            sock.sendall(data)
            read_until(i + 1)
        for _, data in ARIA_OPEN + ARIA_DRIVE[:1]:
            sock.sendall(data)
        read_until(5)  # 3 handshake replies, CONFIG, a SIP
        del packets[:]
        sock.sendall(encode_command(Command.VEL, 200))
        for _ in range(6):
            sock.sendall(encode_command(Command.PULSE))
            read_until(len(packets) + 1)
        v = [round((s.lvel + s.rvel) / 2) for s in map(decode_sip, (p for p in packets if p.id in (0x32, 0x33)))]
        first = next(i for i, x in enumerate(v) if x)  # a SIP already on its way may come first
        assert first >= 2 and v[first:first + 2] == [30, 60]
