"""The emulated firmware's state machine, byte for byte against the protocol vectors (SimClock only)."""

from __future__ import annotations

import pytest

from drivers.sip import (
    Command,
    PacketType,
    decode_config,
    decode_identity,
    decode_sip,
    encode_command,
    frame,
)
from helpers import protocol_vectors
from mock_robot import RobotSettings, SipTypePolicy, State
from wire import ARIA_CONNECT_SERIAL_PREFIX, ARIA_DISCONNECT, ARIA_DRIVE, ARIA_OPEN, ARIA_SYNC, sim_robot

VECTORS = {
    v["name"]: bytes.fromhex(v["bytes_hex"])
    for v in protocol_vectors()["vectors"]
}


def test_handshake_byte_for_byte():
    r = sim_robot(RobotSettings(name="MobileSim"))
    r.send(VECTORS["SYNC0"])
    assert bytes(r.sent.raw) == VECTORS["SYNC0"]
    r.send(VECTORS["SYNC1"])
    assert bytes(r.sent.raw) == VECTORS["SYNC0"] + VECTORS["SYNC1"]
    r.send(VECTORS["SYNC2"])
    assert bytes(r.sent.raw) == (
        VECTORS["SYNC0"] + VECTORS["SYNC1"] + VECTORS["SYNC2 reply (robot->client, MobileSim style)"]
    )
    assert r.firmware.state is State.READY


def test_config_reply_matches_the_aria_accepted_vector():
    r = sim_robot()
    r.connect()
    r.send(VECTORS["CONFIG 1"])
    assert bytes(r.sent.raw).endswith(VECTORS["CONFIG reply 0x20 (robot->client)"])


def test_config_reports_the_current_limits():
    r = sim_robot()
    r.connect()
    r.command(Command.SETV, 400)
    r.command(Command.SETRA, -50)
    r.command(Command.CONFIG, 1)
    cfg = decode_config(r.sent.take()[-1])
    assert (cfg.trans_vel_max, cfg.rot_decel, cfg.watchdog_ms, cfg.sip_cycle_ms, cfg.reset_baud) == (400, 50, 2000, 100, 2)


def test_aria_connect_sequence_with_serial_garbage():
    r = sim_robot(RobotSettings(subclass="p3dx-sh"))
    r.send(ARIA_CONNECT_SERIAL_PREFIX)
    for _, data in ARIA_SYNC:
        r.send(data)
    replies = r.sent.take()
    assert [p.id for p in replies] == [0, 1, 2]
    ident = decode_identity(replies[2])
    assert (ident.name, ident.robot_class, ident.subclass) == ("MockP3DX", "Pioneer", "p3dx-sh")
    for _, data in ARIA_OPEN:
        r.send(data)
    assert r.firmware.state is State.OPEN
    assert [p.id for p in r.sent.take()] == [PacketType.CONFIG]
    r.run(0.5)
    sips = [decode_sip(p) for p in r.sent.take()]
    assert len(sips) == 5 and not any(s.motors_enabled for s in sips)  # disabled after connect
    for _, data in ARIA_DRIVE:
        r.send(data)
    r.run(2.0, pulse=True)
    last = decode_sip(r.sent.take()[-1])
    assert last.motors_enabled and last.moving and (last.lvel, last.rvel) == (250, 250)
    for _, data in ARIA_DISCONNECT:
        r.send(data)
    assert r.firmware.state is State.NOSYNC
    r.run(1.0)
    assert r.sent.take() == []
    assert r.firmware.reader.stats.garbage_bytes == len(ARIA_CONNECT_SERIAL_PREFIX)
    assert r.firmware.reader.stats.dropped == 0 and r.firmware.counters.unknown == 0
    # the command log holds every command with its receive time, in order
    names = [c.command for _, c in r.firmware.commands()]
    assert names[-2:] == [Command.ENABLE, Command.CLOSE]


def test_stale_session_close_is_honoured_and_resync_works():
    r = sim_robot()
    r.connect()
    r.run(0.3)
    r.sent.take()
    r.send(VECTORS["SYNC0"])  # a new client: PULSE to an open robot, no echo
    r.run(0.1)
    assert [p.id for p in r.sent.take()] == [PacketType.SIP_STOPPED]
    r.send(VECTORS["CLOSE (ARIA form)"])
    assert r.firmware.state is State.NOSYNC
    r.send(VECTORS["SYNC0"])
    assert [p.id for p in r.sent.take()] == [0]


def test_stale_stream_after_a_dead_client_is_0x32_even_when_it_was_moving():
    r = sim_robot()
    r.connect()
    r.command(Command.VEL, 300)
    r.run(1.0, pulse=True)
    assert r.sent.take()[-1].id == PacketType.SIP_MOVING
    r.run(4.0)  # the client dies: the watchdog halts the wheels
    for _ in range(5):  # the client's successor keeps sending SYNC0 (= PULSE) and sees SIPs
        r.send(VECTORS["SYNC0"])
        r.run(0.5)
    assert {p.id for p in r.sent.take()[-10:]} == {PacketType.SIP_STOPPED}
    assert r.firmware.counters.watchdog_trips == 1


def test_always_0x32_policy():
    r = sim_robot(RobotSettings(sip_type=SipTypePolicy.ALWAYS_STOPPED))
    r.connect()
    r.command(Command.VEL, 300)
    r.run(1.0, pulse=True)
    assert {p.id for p in r.sent.take()} == {PacketType.SIP_STOPPED}


def test_bare_open_close_of_p2os_and_out_of_sequence_sync():
    r = sim_robot()
    r.send(VECTORS["SYNC1"])  # out of sequence: answered and adopted (MobileSim)
    r.send(VECTORS["SYNC2"])
    assert [p.id for p in r.sent.take()] == [1, 2]
    assert r.firmware.counters.out_of_sequence_syncs == 1
    r.send(VECTORS["OPEN (no arg, manual/p2os form)"])
    assert r.firmware.state is State.OPEN
    r.send(VECTORS["CLOSE (no arg, manual/p2os form)"])
    assert r.firmware.state is State.NOSYNC


def test_close_in_every_state():
    for steps in range(4):
        r = sim_robot()
        for _, data in (ARIA_SYNC + ARIA_OPEN[:1])[:steps]:
            r.send(data)
        r.send(VECTORS["CLOSE (ARIA form)"])
        assert r.firmware.state is State.NOSYNC


def test_commands_before_the_session_are_ignored_and_counted():
    r = sim_robot()
    r.command(Command.ENABLE, 1)
    r.command(Command.VEL, 500)
    r.command(Command.CONFIG, 1)
    assert r.sent.take() == [] and r.firmware.counters.out_of_state == 3
    r.send(*(d for _, d in ARIA_SYNC))
    r.command(Command.CONFIG, 1)  # the session starts at SYNC2 (MobileSim): CONFIG answered before OPEN
    assert [p.id for p in r.sent.take()] == [0, 1, 2, PacketType.CONFIG]
    r.run(1.0)
    assert r.firmware.counters.sips_sent == 0  # ... but SIPs only after OPEN


def test_malformed_and_unknown_packets_are_skipped_and_counted():
    r = sim_robot()
    r.connect()
    good = encode_command(Command.VEL, 100)
    bad_checksum = good[:-1] + bytes([good[-1] ^ 0xFF])
    r.send(b"\x00\x01garbage", bad_checksum, b"\xfa\xfb\x01", frame(0x7E), frame(99, b"\x3b\x01\x00"))
    r.send(good[:4])
    r.send(good[4:])  # split across reads
    c = r.firmware.counters
    assert c.unknown == 2 and r.firmware.reader.stats.bad_checksum == 1 and r.firmware.reader.stats.dropped >= 2
    assert c.commands[Command.VEL] == 1
    r.run(1.0, pulse=True)
    assert r.firmware.velocity[0] == pytest.approx(100)


def test_sip_fields_encode_like_the_vector():
    r = sim_robot()
    r.connect()
    r.command(Command.SONAR, 0)
    r.run(0.1)
    sip = decode_sip(r.sent.take()[-1])
    assert (sip.digin, sip.digout, sip.temperature, sip.battery, sip.flags) == (0xFF, 0xFF, -127, 125, 0x0001)
    assert sip.rotvel_x10 == 0 and sip.sonars == ()


def test_sonar_fixed_readings():
    r = sim_robot(RobotSettings(sonar_range_mm=5000))
    r.connect()
    r.run(0.1)
    sip = decode_sip(r.sent.take()[-1])
    assert sip.sonars == tuple((i, 5000) for i in range(16)) and sip.flags & 0x1E == 0x1E


def test_encoder_stream_follows_each_sip():
    r = sim_robot()
    r.connect()
    r.command(Command.ENCODER, 2)
    r.command(Command.VEL, 200)
    r.run(1.0, pulse=True)
    ids = r.sent.ids()
    assert len(ids) >= 18 and len(ids) % 2 == 0 and set(ids[1::2]) == {PacketType.ENCODER} and set(ids[::2]) <= {0x32, 0x33}
    r.command(Command.ENCODER, 0)
    r.sent.take()
    r.run(0.3, pulse=True)
    assert PacketType.ENCODER not in r.sent.ids()


def test_hostbaud_and_battest_recorded():
    r = sim_robot()
    r.connect()
    r.send(bytes.fromhex("FAFB06323B0200343B"))  # HOSTBAUD 2 as ARIA sends it
    assert r.firmware.host_baud == 38400
    r.command(Command.BATTEST, 110)
    r.run(0.1)
    assert decode_sip(r.sent.take()[-1]).battery == 110
