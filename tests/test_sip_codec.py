"""The codec against the byte-exact protocol vectors, and its framer against hostile streams."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import sip
from drivers.sip import (
    Command,
    CommandPacket,
    Packet,
    PacketReader,
    StandardSip,
    decode_command,
    decode_config,
    decode_identity,
    decode_sip,
    encode_command,
    encode_config,
    encode_encoder,
    encode_identity,
    encode_sip,
)
from helpers import protocol_vectors
from wire import decode_encoder, vel2_argument

VECTORS = protocol_vectors()
BY_NAME = {v["name"]: bytes.fromhex(v["bytes_hex"]) for v in VECTORS["vectors"]}

# host -> robot vectors: (name, command, argument, comStr NUL)
COMMAND_VECTORS = [
    ("SYNC0", Command.PULSE, None, False),
    ("SYNC1", Command.OPEN, None, False),
    ("SYNC2", Command.CLOSE, None, False),
    ("OPEN (no arg, manual/p2os form)", Command.OPEN, None, False),
    ("OPEN (ARIA form)", Command.OPEN, 1, False),
    ("ENABLE 1", Command.ENABLE, 1, False),
    ("ENABLE 0", Command.ENABLE, 0, False),
    ("PULSE", Command.PULSE, None, False),
    ("VEL 200", Command.VEL, 200, False),
    ("RVEL -10", Command.RVEL, -10, False),
    ("VEL2 left=+200 right=+100 mm/s", Command.VEL2, vel2_argument(200, 100), False),
    ("VEL2 left=-200 right=+200 mm/s", Command.VEL2, vel2_argument(-200, 200), False),
    ("CLOSE (no arg, manual/p2os form)", Command.CLOSE, None, False),
    ("CLOSE (ARIA form)", Command.CLOSE, 1, False),
    ("CONFIG 1", Command.CONFIG, 1, False),
    ("SONAR 1", Command.SONAR, 1, False),
    ("SETO", Command.SETO, None, False),
    ("ENCODER 2", Command.ENCODER, 2, False),
    ("STOP", Command.STOP, None, False),
    ("E_STOP", Command.E_STOP, None, False),
    ("SAY one duration/tone pair (comStrN form)", Command.SAY, bytes([5, 0x40]), False),
    ("SIM_MESSAGE 'hi' (comStr form)", Command.SIM_MESSAGE, "hi", True),
    ("SIM_RESET", Command.SIM_RESET, None, False),
    ("SIM_STAT 2", Command.SIM_STAT, 2, False),
]
SIMULATOR_VECTORS = {  # checked in test_simulator.py
    "SYNC2 reply (robot->client, AMRISim)",
    "SIM_SET_POSE x=-1000 y=-1500 th=0",
    "SIM_SET_POSE x=2500 y=0 th=-90",
    "SIMSTAT 0x62 (robot->client)",
    "CONFIG reply 0x20 (robot->client, AMRISim)",
    "SIP 0x32 (robot->client, AMRISim)",
}


def test_every_vector_is_covered():
    covered = {name for name, *_ in COMMAND_VECTORS} | {
        "SYNC2 reply (robot->client, MobileSim style)",
        "SIP 0x33 (standard motor packet)",
        "CONFIG reply 0x20 (robot->client)",
        "Encoder packet 0x90",
    } | SIMULATOR_VECTORS
    assert covered == set(BY_NAME)


@pytest.mark.parametrize("name,command,arg,nul", COMMAND_VECTORS, ids=[c[0] for c in COMMAND_VECTORS])
def test_command_vectors_both_directions(name, command, arg, nul):
    wire = BY_NAME[name]
    assert encode_command(command, arg, nul=nul) == wire
    (packet,) = PacketReader().feed(wire)
    decoded = decode_command(packet)
    assert decoded.command == command
    if isinstance(arg, int):
        assert decoded.arg == arg
    elif arg is not None:
        expected = arg.encode() if isinstance(arg, str) else arg
        assert decoded.text == expected and decoded.arg is None
    else:
        assert decoded == CommandPacket(command)


def test_vel2_split_on_robot_side():
    (packet,) = PacketReader().feed(BY_NAME["VEL2 left=-200 right=+200 mm/s"])
    assert sip.split_vel2(decode_command(packet).arg) == (-200, 200)
    (packet,) = PacketReader().feed(BY_NAME["VEL2 left=+200 right=+100 mm/s"])
    assert sip.split_vel2(decode_command(packet).arg) == (200, 100)


def test_hand_worked_checksums():
    assert sip.checksum(bytes.fromhex("0B3BC800")) == 0xD33B
    assert sip.checksum(bytes.fromhex("151B0A00")) == 0x1F1B
    assert sip.checksum(bytes.fromhex("0F2B020540")) == 0x1170  # odd length: XOR branch
    assert sip.checksum(b"\x01") == 0x0001


def test_sip_vector_decodes_every_field():
    (packet,) = PacketReader().feed(BY_NAME["SIP 0x33 (standard motor packet)"])
    got = decode_sip(packet)
    fields = VECTORS["sip_fields"]
    assert got.moving and packet.id == fields["type"]
    for name in ("xpos", "thpos", "lvel", "rvel", "battery", "stall_bumpers", "control", "flags", "compass",
                 "grip_state", "anport", "analog", "digin", "digout", "battery_x10", "charge_state",
                 "fault_flags", "latvel", "temperature", "soc"):
        assert getattr(got, name) == fields[name], name
    assert got.ypos == fields["ypos"] & 0xFFFF and got.ypos & 0x7FFF == VECTORS["sip_decoded_as_aria"]["y_raw15"]
    assert got.rotvel_x10 == fields["rotvel_x10"]
    assert [list(s) for s in got.sonars] == fields["sonars"]
    assert got.uc_time is None and got.flags3 is None  # absent optional tail
    assert got.motors_enabled and got.battery_volts == pytest.approx(12.5)
    assert encode_sip(got) == BY_NAME["SIP 0x33 (standard motor packet)"]


def test_short_sip_accepted_like_aria_but_cut_head_refused():
    minimal = StandardSip(xpos=5, ypos=6, thpos=7)
    got = decode_sip(Packet(0x32, sip.encode_sip(minimal)[4:-2]))
    assert (got.xpos, got.ypos, got.thpos, got.grip_state) == (5, 6, 7, None)
    with pytest.raises(sip.CodecError, match="byte 4"):
        decode_sip(Packet(0x32, b"\x01\x00\x02\x00"))


def test_config_vector_round_trip():
    wire = BY_NAME["CONFIG reply 0x20 (robot->client)"]
    (packet,) = PacketReader().feed(wire)
    cfg = decode_config(packet)
    assert (cfg.subclass, cfg.serial, cfg.name, cfg.firmware_version) == ("p3dx", "MOCK0001", "MockP3DX", "MOCK-1.0")
    assert (cfg.trans_vel_top, cfg.rot_vel_top, cfg.trans_vel_max, cfg.rot_vel_max) == (2200, 500, 1500, 100)
    assert (cfg.watchdog_ms, cfg.sip_cycle_ms, cfg.reset_baud) == (2000, 100, 2)
    assert cfg.gyro_rate_limit == 0 and cfg.high_temperature_shutdown is None  # stops after GyroRateLimit
    assert encode_config(cfg) == wire


def test_identity_and_encoder_vectors():
    wire = BY_NAME["SYNC2 reply (robot->client, MobileSim style)"]
    (packet,) = PacketReader().feed(wire)
    ident = decode_identity(packet)
    assert (ident.name, ident.robot_class, ident.subclass) == ("MobileSim", "Pioneer", "p3dx")
    assert encode_identity(ident) == wire
    wire = BY_NAME["Encoder packet 0x90"]
    (packet,) = PacketReader().feed(wire)
    counts = decode_encoder(packet)
    assert (counts.left, counts.right) == (100000, -2500)
    assert encode_encoder(counts) == wire


def test_out_of_range_arguments_are_refused():
    with pytest.raises(sip.CodecError):
        encode_command(Command.VEL, 70000)
    with pytest.raises(sip.CodecError):
        encode_command(Command.SAY, "x" * 200)


def test_reader_counts_what_it_drops():
    good = BY_NAME["VEL 200"]
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    reader = PacketReader()
    got = reader.feed(b"WMS2\r" + bytes(bad) + b"\xfa\xfb\x01" + good)
    assert [p.to_bytes() for p in got] == [good]
    assert reader.stats.bad_checksum == 1 and reader.stats.bad_count == 1
    assert reader.stats.garbage_bytes >= 5 and reader.stats.packets == 1


def test_position_unwrap_across_the_15_bit_boundary():
    assert sip.position_delta(3, 32760) == 11
    assert sip.position_delta(32760, 3) == -11
    assert sip.position_delta(0x8000 | 10, 5) == 5  # bit 15 is masked off, as ARIA does
    assert sip.heading_delta(-2047, 2047) == 2


# --- properties --------------------------------------------------------------------------------

int_args = st.integers(min_value=-0xFFFF, max_value=0xFFFF)


@given(command=st.integers(0, 255), arg=st.one_of(st.none(), int_args, st.binary(max_size=199)))
def test_command_round_trip(command, arg):
    (packet,) = PacketReader().feed(encode_command(command, arg))
    got = decode_command(packet)
    assert got.command == command
    if isinstance(arg, int):
        assert got.arg == arg
    elif isinstance(arg, bytes):
        assert got.text == arg
    else:
        assert got.arg is None and got.text is None


sip_strategy = st.fixed_dictionaries({  # the rest at their defaults (builds() would draw them too)
    "moving": st.booleans(),
    "xpos": st.integers(0, 0xFFFF),
    "ypos": st.integers(0, 0xFFFF),
    "thpos": st.integers(-2048, 2047),
    "lvel": st.integers(-32768, 32767),
    "rvel": st.integers(-32768, 32767),
    "battery": st.integers(0, 255),
    "flags": st.integers(0, 0xFFFF),
    "sonars": st.lists(st.tuples(st.integers(0, 31), st.integers(0, 0xFFFF)), max_size=16).map(tuple),
    "grip_state": st.integers(0, 255),
    "anport": st.integers(0, 255),
    "analog": st.integers(0, 255),
    "digin": st.integers(0, 255),
    "digout": st.integers(0, 255),
    "battery_x10": st.one_of(st.none(), st.integers(0, 0xFFFF)),
}).map(lambda fields: StandardSip(**fields))


def _normalised(s: StandardSip) -> StandardSip:
    """Optional fields end at the first absent one."""
    values = s._asdict()
    gone = False
    for name, _kind in sip._SIP_TAIL:
        gone = gone or values[name] is None
        if gone:
            values[name] = None
    return StandardSip(**values)


@given(sip_strategy)
def test_sip_round_trip(s):
    (packet,) = PacketReader().feed(encode_sip(s))
    assert decode_sip(packet) == _normalised(s)


packets = st.lists(
    st.builds(lambda c, a: encode_command(c, a), st.integers(0, 255), st.one_of(st.none(), int_args)), max_size=12
)
# Garbage without 0xFA cannot hold a header; with one, a forged packet passes with p = 2**-16, the
# protocol's own limit, so such garbage is exercised separately below.
garbage = st.binary(max_size=40).map(lambda b: b.replace(b"\xfa", b"\x00"))


@settings(max_examples=300)
@given(pkts=packets, junk=st.lists(garbage, min_size=13, max_size=13), cuts=st.lists(st.integers(0, 600), max_size=20))
def test_garbage_and_splits_yield_exactly_the_valid_packets(pkts, junk, cuts):
    stream = b"".join(j + p for j, p in zip(junk, pkts, strict=False)) + junk[-1]
    points = sorted({min(c, len(stream)) for c in cuts})
    chunks = [stream[a:b] for a, b in zip([0, *points], [*points, len(stream)], strict=True)]
    reader = PacketReader()
    got = [p.to_bytes() for chunk in chunks for p in reader.feed(chunk)]
    assert got == pkts


@given(st.binary(max_size=300), st.lists(st.integers(0, 300), max_size=10))
def test_reader_never_raises_on_any_bytes(data, cuts):
    reader = PacketReader()
    points = sorted({min(c, len(data)) for c in cuts})
    for a, b in zip([0, *points], [*points, len(data)], strict=True):
        for packet in reader.feed(data[a:b]):
            assert packet.to_bytes()  # whatever passes is a well-formed packet
    assert reader.pending <= max(len(data), 1)


@given(pkts=packets, prefix=st.binary(max_size=8))
def test_header_shaped_garbage_does_not_swallow_good_packets(pkts, prefix):
    # a truncated header and count in front of real packets: they must all still come out
    stream = b"\xfa\xfb\x40" + prefix + b"".join(pkts) + b"\x00" * 0x40
    got = [p.to_bytes() for p in PacketReader().feed(stream)]
    assert got[-len(pkts):] == pkts if pkts else True


@given(st.floats(-1000, 1000), st.floats(-1000, 1000))
def test_vel2_packing_round_trip(left, right):
    l_units = max(-128, min(127, round(left / 20)))
    r_units = max(-128, min(127, round(right / 20)))
    assert sip.split_vel2(vel2_argument(left, right)) == (l_units * 20, r_units * 20)


# --- noise bursts that look like a header (issue 11) -------------------------------------------

BURST = b"\xfa\xfb\xf9"  # a header with the largest count: 249 bytes the reader must not wait for


def _sips(n: int) -> list[bytes]:
    return [encode_sip(StandardSip(xpos=100 + i, ypos=7, thpos=i, battery=125)) for i in range(n)]


def test_a_bogus_header_burst_withholds_no_good_sip():
    good = _sips(10)
    reader = PacketReader()
    assert [p.to_bytes() for p in reader.feed(good[0])] == [good[0]]
    assert reader.feed(BURST) == []
    for s in good[1:]:  # each SIP comes out as soon as its own bytes are in
        assert [p.to_bytes() for p in reader.feed(s)] == [s]
    assert reader.stats.resyncs == 1 and reader.stats.garbage_bytes >= len(BURST)


def test_a_partial_packet_whose_bytes_stopped_is_dropped():
    good = _sips(1)[0]
    reader = PacketReader()
    assert reader.feed(BURST + b"\x00", now=0.0) == []
    assert reader.feed(good[:5], now=0.5) == []  # the burst timed out; this is the start of a packet
    assert [p.to_bytes() for p in reader.feed(good[5:], now=0.501)] == [good]
    assert reader.stats.timeouts == 1


@given(
    k=st.integers(1, 8),
    bursts=st.lists(st.tuples(st.integers(3, 249), st.binary(max_size=4)), min_size=1, max_size=3),
    where=st.integers(0, 8),
)
def test_any_bogus_header_burst_delays_no_sip_past_its_own_bytes(k, bursts, where):
    good = _sips(k + 1)
    noise = b"".join(b"\xfa\xfb" + bytes((count,)) + tail.replace(b"\xfa", b"\x00") for count, tail in bursts)
    reader = PacketReader()
    assert [p.to_bytes() for p in reader.feed(good[0])] == [good[0]]
    got = []
    for i, s in enumerate(good[1:]):
        if i == min(where, k - 1):
            reader.feed(noise)
        got += [p.to_bytes() for p in reader.feed(s)]
        assert got[-1:] == [s]  # delivered with its own last byte, not held for the burst's count
    assert got == good[1:]
