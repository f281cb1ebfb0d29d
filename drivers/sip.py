"""The ARIA/SIP wire codec, both directions, no I/O.

The driver encodes commands and decodes robot packets; the emulator (`mock_robot`) decodes commands
and encodes robot packets, with these same functions, so the two sides cannot drift apart.

Frame: ``FA FB <count> <id> <data...> <ck_hi> <ck_lo>``; count = 1 + len(data) + 2. Data fields are
little-endian; the checksum (big-endian word sum, odd byte XORed in) is sent high byte first.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, is_dataclass
from enum import IntEnum
from typing import Annotated, Any, NamedTuple, get_type_hints

from drivers.geometry import wrap_angle

HEADER = b"\xfa\xfb"
MAX_COUNT = 249  # manual: byte count at most 249
MIN_COUNT = 3  # id + two checksum bytes

ARG_INT = 0x3B  # non-negative integer, u16 LE
ARG_NINT = 0x1B  # negative integer: u16 LE magnitude
ARG_STR = 0x2B  # length byte, then that many bytes


class Command(IntEnum):
    """Host-to-robot command numbers (ARIA `ArCommands.h`). 0/1/2 are SYNC0/1/2 before the handshake."""

    PULSE = 0
    OPEN = 1
    CLOSE = 2
    POLLING = 3
    ENABLE = 4
    SETA = 5
    SETV = 6
    SETO = 7
    MOVE = 8
    ROTATE = 9
    SETRV = 10
    VEL = 11
    HEAD = 12
    DHEAD = 13
    SAY = 15
    JOYINFO = 17
    CONFIG = 18
    ENCODER = 19
    SETRVDIR = 20
    RVEL = 21
    DCHEAD = 22
    SETRA = 23
    SONAR = 28
    STOP = 29
    DIGOUT = 30
    VEL2 = 32
    GRIPPER = 33
    IOREQUEST = 40
    BUMPSTALL = 44
    HOSTBAUD = 50
    E_STOP = 55
    BATTERYINFO = 62
    REVCOUNT = 88  # calibration (ARIA's comInt(88), RosAria's ~RevCount): encoder ticks per revolution
    DRIFTFACTOR = 89  # calibration (~DriftFactor): the odometry's drift correction
    TICKSMM = 93  # calibration (~TicksMM): encoder ticks per mm
    SIM_SET_POSE = 224  # MobileSim/AMRISim only: move the true pose (odometry unchanged)
    SIM_RESET = 225  # MobileSim/AMRISim only: true pose to the start pose, odometry to 0
    SIM_STAT = 237  # MobileSim/AMRISim only: 0 stop, 1 one SIMSTAT, 2 one before every SIP
    SIM_MESSAGE = 238
    BATTEST = 250


SYNC0, SYNC1, SYNC2 = Command.PULSE, Command.OPEN, Command.CLOSE


class PacketType(IntEnum):
    """Robot-to-host packet IDs."""

    SYNC0 = 0x00
    SYNC1 = 0x01
    SYNC2 = 0x02
    CONFIG = 0x20
    SIP_STOPPED = 0x32
    SIP_MOVING = 0x33
    SIMSTAT = 0x62
    ENCODER = 0x90


SIP_TYPES = frozenset({PacketType.SIP_STOPPED, PacketType.SIP_MOVING})
_SIP_MOVING = int(PacketType.SIP_MOVING)  # a plain int: compared with every SIP's id

# HOSTBAUD codes (CONFIG HostBaud uses the same table).
BAUD_CODES: dict[int, int] = {9600: 0, 19200: 1, 38400: 2, 57600: 3, 115200: 4}


class CodecError(ValueError):
    """A value that cannot be put on the wire, or a packet that cannot be decoded."""


def checksum(body: bytes | bytearray, start: int = 0, end: int | None = None) -> int:
    """ARIA's checksum over id + data (`body[start:end]`): sum of big-endian 16-bit words, an odd last
    byte XORed in. Summed as high bytes * 256 + low bytes: two C-level sums instead of a loop per word."""
    end = len(body) if end is None else end
    words_end = end - ((end - start) & 1)
    c = ((sum(body[start:words_end:2]) << 8) + sum(body[start + 1 : words_end : 2])) & 0xFFFF
    return c ^ body[end - 1] if words_end != end else c


def frame(packet_id: int, data: bytes = b"") -> bytes:
    """One whole packet on the wire."""
    count = len(data) + 3
    if not 0 <= packet_id <= 0xFF:
        raise CodecError(f"packet id {packet_id} is not a byte")
    if count > MAX_COUNT:
        raise CodecError(f"packet of {count} counted bytes exceeds the limit of {MAX_COUNT}")
    body = bytes((packet_id,)) + data
    c = checksum(body)
    return HEADER + bytes((count,)) + body + bytes((c >> 8, c & 0xFF))


# --- host -> robot -----------------------------------------------------------------------------


def encode_command(command: int, arg: int | bytes | str | None = None, *, nul: bool = False) -> bytes:
    """A command packet: no argument, an int (sign-magnitude), or a string (`nul` adds ARIA's comStr NUL)."""
    if arg is None:
        return frame(command)
    if isinstance(arg, (bytes, str)):
        text = arg.encode("latin-1") if isinstance(arg, str) else arg
        if len(text) > 199:
            raise CodecError(f"string argument of {len(text)} bytes exceeds ARIA's 199")
        return frame(command, bytes((ARG_STR, len(text))) + text + (b"\x00" if nul else b""))
    value = int(arg)
    if abs(value) > 0xFFFF:
        raise CodecError(f"integer argument {value} does not fit 16 bits of magnitude")
    return frame(command, bytes((ARG_INT if value >= 0 else ARG_NINT,)) + struct.pack("<H", abs(value)))


def split_vel2(arg: int, divisor: int = 20) -> tuple[int, int]:
    """Robot side of VEL2: (left, right) in mm/s from the (sign-magnitude decoded) argument."""
    word = arg & 0xFFFF
    left, right = word >> 8, word & 0xFF
    return (left - 256 if left & 0x80 else left) * divisor, (right - 256 if right & 0x80 else right) * divisor


class Packet(NamedTuple):
    """A packet that passed framing and checksum. A named tuple, as `StandardSip`: the framer makes
    one per packet, and a tuple is made in one call (a frozen dataclass pays a call per field)."""

    id: int
    data: bytes = b""

    def to_bytes(self) -> bytes:
        return frame(self.id, self.data)


@dataclass(frozen=True)
class CommandPacket:
    """A decoded host command. `arg` is None when the command carried no integer."""

    command: int
    arg: int | None = None
    text: bytes | None = None
    data: bytes = field(default=b"", repr=False, compare=False)  # the raw argument bytes (SIM_SET_POSE)

    def int_arg(self, default: int = 0) -> int:
        """The integer argument; a missing one reads as `default` (p2os sends OPEN, CLOSE bare)."""
        return default if self.arg is None else self.arg


def decode_command(packet: Packet) -> CommandPacket:
    """Parse by command number; trailing or missing argument bytes are tolerated, never rejected."""
    data = packet.data
    if not data:
        return CommandPacket(packet.id)
    kind = data[0]
    if kind in (ARG_INT, ARG_NINT):
        raw = data[1:3].ljust(2, b"\x00")
        magnitude = struct.unpack("<H", raw)[0]
        return CommandPacket(packet.id, -magnitude if kind == ARG_NINT else magnitude, data=data)
    if kind == ARG_STR:
        length = data[1] if len(data) > 1 else 0
        return CommandPacket(packet.id, None, bytes(data[2 : 2 + length]), data=data)
    return CommandPacket(packet.id, data=data)


# --- framing of a byte stream ------------------------------------------------------------------


@dataclass
class ReaderStats:
    """What the reader kept and what it threw away, and why."""

    packets: int = 0
    garbage_bytes: int = 0  # bytes skipped while hunting for FA FB
    bad_checksum: int = 0
    bad_count: int = 0  # impossible byte count (< 3 or > 249)
    resyncs: int = 0  # partial packets given up for a later packet that validated (a bogus header)
    timeouts: int = 0  # partial packets dropped because their bytes stopped (ARIA's packet timeout)

    @property
    def dropped(self) -> int:
        return self.bad_checksum + self.bad_count


class PacketReader:
    """Stream framer: feed byte chunks of any size, get whole, checksum-verified packets.

    After a bad checksum or an impossible count it drops only the header's first byte and hunts
    again, so a good packet that garbage had swallowed is still found. A count byte is not trusted
    while its packet is incomplete: if a later ``FA FB`` in the buffer already begins a whole packet
    whose checksum holds, the partial one was noise (``FA FB F9`` on a noisy line) and is dropped, so
    one bogus header cannot hold back the good packets behind it. Given the time (`feed(chunk, now)`),
    a partial packet whose bytes stopped for `partial_timeout` seconds is dropped too, as ARIA does.
    """

    def __init__(self, max_count: int = MAX_COUNT, partial_timeout: float = 0.1) -> None:
        self._buf = b""  # immutable: a packet's data is then one slice, not a slice and a copy
        self.max_count = max_count
        self.partial_timeout = partial_timeout
        self._last_at: float | None = None  # when the last chunk came (only if the caller gives times)
        self.stats = ReaderStats()

    def reset(self) -> None:
        """Forget a partial packet (ARIA drops one whose bytes stop for 100 ms)."""
        self.stats.garbage_bytes += len(self._buf)
        self._buf = b""

    @property
    def pending(self) -> int:
        return len(self._buf)

    def feed(self, chunk: bytes, now: float | None = None) -> list[Packet]:
        """Every whole packet the buffer holds once `chunk` is added. Walks the buffer by index and cuts
        what it used once at the end (cutting per packet would copy the rest of it each time)."""
        if now is not None:
            if self._buf and self._last_at is not None and now - self._last_at > self.partial_timeout:
                self.stats.timeouts += 1
                self.reset()
            self._last_at = now
        buf = self._buf = self._buf + chunk
        st, max_count = self.stats, self.max_count
        out: list[Packet] = []
        pos, n = 0, len(buf)
        while True:
            start = buf.find(HEADER, pos)
            if start < 0:
                keep = 1 if n > pos and buf[n - 1] == HEADER[0] else 0
                st.garbage_bytes += n - pos - keep
                pos = n - keep
                break
            if start != pos:
                st.garbage_bytes += start - pos
                pos = start
            if n - pos < 3:
                break
            count = buf[pos + 2]
            if count < MIN_COUNT or count > max_count:
                st.bad_count += 1
                st.garbage_bytes += 1
                pos += 1
                continue
            end = pos + 3 + count
            if end > n:  # a partial packet: noise, if a later header already begins a valid one
                later = buf.find(HEADER, pos + 1) if n - pos > 3 + MIN_COUNT else -1
                if later >= 0:
                    later = self._valid_from(later)
                if later < 0:
                    break
                st.resyncs += 1
                st.garbage_bytes += later - pos
                pos = later
                continue
            if checksum(buf, pos + 3, end - 2) != (buf[end - 2] << 8 | buf[end - 1]):
                st.bad_checksum += 1
                st.garbage_bytes += 1
                pos += 1
                continue
            out.append(tuple.__new__(Packet, (buf[pos + 3], buf[pos + 4 : end - 2])))  # Packet(...) minus a call
            pos = end
        self._buf = buf[pos:]
        if out:
            st.packets += len(out)
        return out

    def _valid_at(self, i: int) -> bool:
        """Whether a whole packet with a good checksum starts at buf[i] (a header is there)."""
        buf = self._buf
        if len(buf) < i + 3:
            return False
        count = buf[i + 2]
        end = i + 3 + count
        if count < MIN_COUNT or count > self.max_count or len(buf) < end:
            return False
        return checksum(buf, i + 3, end - 2) == (buf[end - 2] << 8 | buf[end - 1])

    def _valid_from(self, i: int) -> int:
        """The first header from buf[i] on that begins a whole packet whose checksum holds, or -1."""
        while i >= 0 and not self._valid_at(i):
            i = self._buf.find(HEADER, i + 1)
        return i


# --- robot -> host: typed field tables ---------------------------------------------------------

_FORMATS = {"u8": "<B", "i8": "<b", "u16": "<H", "i16": "<h", "u32": "<I", "i32": "<i"}


class _Cursor:
    def __init__(self, data: bytes) -> None:
        self.data, self.pos = data, 0

    @property
    def remaining(self) -> int:
        return len(self.data) - self.pos

    def read(self, kind: str) -> Any:
        if kind == "str":
            end = self.data.find(b"\x00", self.pos)
            if end < 0:
                end = len(self.data)
            text = self.data[self.pos : end].decode("latin-1")
            self.pos = min(end + 1, len(self.data))
            return text
        fmt = _FORMATS[kind]
        size = struct.calcsize(fmt)
        if self.remaining < size:
            raise CodecError(f"packet ends at byte {len(self.data)} inside a {kind} field at byte {self.pos}")
        (value,) = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += size
        return value


def _pack(kind: str, value: Any) -> bytes:
    if kind == "str":
        return str(value).encode("latin-1") + b"\x00"
    fmt = _FORMATS[kind]
    if kind in ("u16", "u32", "u8"):
        value = int(value) & ((1 << (8 * struct.calcsize(fmt))) - 1)
    return struct.pack(fmt, int(value))


def _kinds(cls: type) -> list[tuple[str, str]]:
    """(field, wire kind) in wire order: `_wire` metadata of a dataclass, `Annotated` of a named tuple."""
    if is_dataclass(cls):
        return [(f.name, f.metadata["wire"]) for f in fields(cls) if "wire" in f.metadata]
    hints = get_type_hints(cls, include_extras=True)
    return [(name, hint.__metadata__[0]) for name, hint in hints.items() if hasattr(hint, "__metadata__")]


def _wire(kind: str, default: Any = None) -> Any:
    return field(default=default, metadata={"wire": kind})


_MASKS = {"u8": 0xFF, "u16": 0xFFFF, "u32": 0xFFFFFFFF}  # an unsigned field's value is cut to its width


class _Packer:
    """A field table's values on the wire, each as `_pack` writes it, but each run of numbers in one `struct`
    call (a SIP's head: ten fields, one call), compiled once per number of fields present. The emulator writes
    a SIP and a SIMSTAT ten times a second a robot; field by field they were a tenth of a lock-step tick."""

    def __init__(self, table: list[tuple[str, str]]) -> None:
        self.table = table
        names = [name for name, _ in table]
        # an object's fields in wire order in one call (attrgetter gives a tuple for two names or more)
        self._values: Callable[[Any], tuple[Any, ...]] = (
            operator.attrgetter(*names) if len(names) > 1 else lambda obj: tuple(getattr(obj, n) for n in names))
        self._plans: dict[int, list[tuple[int, int, struct.Struct | None, tuple[int, ...]]]] = {}

    def pack(self, values: Sequence[Any]) -> bytes:
        """The first `len(values)` fields of the table, with these values."""
        plan = self._plans.get(len(values)) or self._compile(len(values))
        return b"".join([str(values[a]).encode("latin-1") + b"\x00" if st is None else _pack_run(st, values[a:b], masks)
                         for a, b, st, masks in plan])

    def present(self, obj: Any) -> bytes:
        """Optional fields in wire order, up to the first absent (None) one."""
        values = self._values(obj)
        return self.pack(values[: values.index(None)] if None in values else values)

    def _compile(self, n: int) -> list[tuple[int, int, struct.Struct | None, tuple[int, ...]]]:
        """(start, end, struct, masks) of each run of numbers among the first n fields; (i, i + 1, None, ()) a string."""
        plan: list[tuple[int, int, struct.Struct | None, tuple[int, ...]]] = []
        start = 0
        for i in range(n + 1):
            if i < n and self.table[i][1] != "str":
                continue
            kinds = [kind for _, kind in self.table[start:i]]
            if kinds:
                plan.append((start, i, struct.Struct("<" + "".join(_FORMATS[k][1] for k in kinds)),
                             tuple(_MASKS.get(k, 0) for k in kinds)))
            if i < n:
                plan.append((i, i + 1, None, ()))
            start = i + 1
        self._plans[n] = plan
        return plan


def _pack_run(st: struct.Struct, values: Sequence[Any], masks: tuple[int, ...]) -> bytes:
    """A run of numbers as `_pack` writes each: cast to int, an unsigned one cut to its width (`masks`, 0: a
    signed one). Values the struct takes as they are (integers in their field's range) are what the cast and the
    cut leave them, so they go in at once; only a run the struct refuses (a float, a negative unsigned) is cast."""
    try:
        return st.pack(*values)
    except struct.error:
        return st.pack(*[int(v) & m if m else int(v) for v, m in zip(values, masks, strict=True)])


def _read_present(cur: _Cursor, table: list[tuple[str, str]]) -> dict[str, Any]:
    """Optional fields in wire order, while the packet still has bytes for them."""
    values: dict[str, Any] = {}
    for name, kind in table:
        if cur.remaining <= 0 or (kind != "str" and cur.remaining < struct.calcsize(_FORMATS[kind])):
            break
        values[name] = cur.read(kind)
    return values


WHEEL_STALL_BITS = 0x0101  # of a SIP's StallAndBumpers: the wheels; the other bits are bumper segments


class StandardSip(NamedTuple):
    """The standard server information packet (0x32 stopped, 0x33 moving), in firmware units.

    `xpos`/`ypos` are the raw 16-bit counters (15 significant bits); tail fields after the sonar
    block are optional on the wire and None when absent. A named tuple (wire kinds `Annotated`), not
    a dataclass as the rarer packets: it is decoded 10 times a second per robot and in bulk when
    replaying, and a tuple is made in one call where a frozen dataclass pays a call per field. Its
    fields: the fixed ones in wire order (head, optional tail), then the two that are not (the packet
    type's motion bit, the sonar block), so a decoded SIP is one struct's values and those two.
    """

    xpos: Annotated[int, "u16"] = 0
    ypos: Annotated[int, "u16"] = 0
    thpos: Annotated[int, "i16"] = 0
    lvel: Annotated[int, "i16"] = 0
    rvel: Annotated[int, "i16"] = 0
    battery: Annotated[int, "u8"] = 0
    stall_bumpers: Annotated[int, "u16"] = 0
    control: Annotated[int, "i16"] = 0
    flags: Annotated[int, "u16"] = 0
    compass: Annotated[int, "u8"] = 0
    # optional tail, in wire order (after the sonar block)
    grip_state: Annotated[int | None, "u8"] = None
    anport: Annotated[int | None, "u8"] = None
    analog: Annotated[int | None, "u8"] = None
    digin: Annotated[int | None, "u8"] = None
    digout: Annotated[int | None, "u8"] = None
    battery_x10: Annotated[int | None, "u16"] = None
    charge_state: Annotated[int | None, "u8"] = None
    rotvel_x10: Annotated[int | None, "i16"] = None
    fault_flags: Annotated[int | None, "u16"] = None
    latvel: Annotated[int | None, "i16"] = None
    temperature: Annotated[int | None, "i8"] = None
    soc: Annotated[int | None, "i8"] = None
    uc_time: Annotated[int | None, "u32"] = None
    flags3: Annotated[int | None, "u32"] = None
    moving: bool = False  # the packet type: 0x33 moving, 0x32 stopped
    sonars: tuple[tuple[int, int], ...] = ()  # (disc, range) readings, between the head and the tail

    @property
    def motors_enabled(self) -> bool:
        return bool(self.flags & 0x0001)

    @property
    def wheel_stall(self) -> int:
        """The stall bits of StallAndBumpers (bit 0 the left wheel, bit 8 the right; 0: none stalled)."""
        return self.stall_bumpers & WHEEL_STALL_BITS

    @property
    def battery_volts(self) -> float:
        return (self.battery_x10 if self.battery_x10 else self.battery) / 10.0


_SIP_HEAD = _kinds(StandardSip)[:10]
_SIP_TAIL = _kinds(StandardSip)[10:]
_SIP_HEAD_SIZE = struct.calcsize("<" + "".join(_FORMATS[kind][1] for _, kind in _SIP_HEAD))


_SONAR = struct.Struct("<BH")  # one reading: disc number, range


class _SipLayout:
    """One shape of SIP (how many sonar readings, how much of the optional tail) compiled from the field
    tables into one `struct` of its head and tail, as a hand-written decoder would spell it out; the
    sonar block between them is skipped there and read as (number, range) pairs."""

    def __init__(self, sonars: int | None, tail: int) -> None:
        block = 0 if sonars is None else 1 + _SONAR.size * sonars  # the count byte, the readings
        kinds = [kind for _, kind in _SIP_HEAD], [kind for _, kind in _SIP_TAIL[:tail]]
        head, rest = ("".join(_FORMATS[kind][1] for kind in part) for part in kinds)
        self.unpack = struct.Struct(f"<{head}{block}x{rest}").unpack_from
        self.sonars = slice(_SIP_HEAD_SIZE + 1, _SIP_HEAD_SIZE + block) if block else slice(0, 0)
        self.absent = (None,) * (len(_SIP_TAIL) - tail)


_SIP_LAYOUTS: dict[int, _SipLayout] = {}  # by data length << 8 | sonar count
_SIP_LAYOUTS_KEPT = 256  # shapes a stream may show: a few; a hostile one is not given unbounded memory


def _sip_layout(data: bytes, key: int) -> _SipLayout:
    """The layout of a SIP of a shape not seen before: read field by field first (a packet cut short
    raises CodecError naming the field and its byte), then compiled."""
    cur = _Cursor(data)
    for _, kind in _SIP_HEAD:
        cur.read(kind)
    sonars = None
    if cur.remaining:
        sonars = cur.read("u8")
        for _ in range(sonars):
            cur.read("u8"), cur.read("u16")
    layout = _SipLayout(sonars, len(_read_present(cur, _SIP_TAIL)))
    if len(_SIP_LAYOUTS) < _SIP_LAYOUTS_KEPT:
        _SIP_LAYOUTS[key] = layout
    return layout


_SIP_HEAD_PACKER, _SIP_TAIL_PACKER = _Packer(_SIP_HEAD), _Packer(_SIP_TAIL)
_TAIL_AT = slice(len(_SIP_HEAD), len(_SIP_HEAD) + len(_SIP_TAIL))  # the tail's fields in a StandardSip


def encode_sip(sip: StandardSip) -> bytes:
    tail: tuple[int | None, ...] = sip[_TAIL_AT]  # type: ignore[assignment]  # the tail's fields: ints or None
    present = tail.index(None) if None in tail else len(tail)  # the optional tail up to its first absent field
    data = (_SIP_HEAD_PACKER.pack(sip[: len(_SIP_HEAD)]) + bytes((len(sip.sonars),))
            + b"".join([_SONAR.pack(number, rng) for number, rng in sip.sonars]) + _SIP_TAIL_PACKER.pack(tail[:present]))
    return frame(PacketType.SIP_MOVING if sip.moving else PacketType.SIP_STOPPED, data)


def decode_sip(packet: Packet) -> StandardSip:
    """Decode a 0x32/0x33 packet; raises CodecError (with the byte offset) if the head is cut short."""
    packet_id, data = packet
    if packet_id not in SIP_TYPES:
        raise CodecError(f"packet 0x{packet_id:02X} is not a standard SIP")
    n = len(data)
    key = n << 8 | data[_SIP_HEAD_SIZE] if n > _SIP_HEAD_SIZE else n << 8  # length and sonar count
    layout = _SIP_LAYOUTS.get(key) or _sip_layout(data, key)
    sonars = tuple(_SONAR.iter_unpack(data[layout.sonars]))
    values = layout.unpack(data) + layout.absent + (packet_id == _SIP_MOVING, sonars)
    return tuple.__new__(StandardSip, values)  # not StandardSip._make: the layout holds every field


@dataclass(frozen=True)
class Identity:
    """The SYNC2 reply: robot name, class and subclass (ARIA refuses unknown subclasses)."""

    name: str
    robot_class: str = "Pioneer"
    subclass: str = "p3dx"


def encode_identity(identity: Identity) -> bytes:
    return frame(
        PacketType.SYNC2,
        b"".join(_pack("str", s) for s in (identity.name, identity.robot_class, identity.subclass)),
    )


def decode_identity(packet: Packet) -> Identity:
    cur = _Cursor(packet.data)
    return Identity(cur.read("str"), cur.read("str"), cur.read("str"))


@dataclass(frozen=True)
class ConfigPacket:
    """The CONFIG packet (0x20) in `ArRobotConfigPacketReader` field order.

    Fields from the first None on are absent from the wire (MobileSim stops after GyroRateLimit;
    ARIA reads missing fields as 0).
    """

    robot_class: str = _wire("str", "Pioneer")
    subclass: str = _wire("str", "p3dx")
    serial: str = _wire("str", "")
    p2os_at: int = _wire("u8", 0)
    rot_vel_top: int = _wire("u16", 0)
    trans_vel_top: int = _wire("u16", 0)
    rot_accel_top: int = _wire("u16", 0)
    trans_accel_top: int = _wire("u16", 0)
    pwm_max: int = _wire("u16", 0)
    name: str = _wire("str", "")
    sip_cycle_ms: int = _wire("u8", 100)
    host_baud: int = _wire("u8", 0)
    aux1_baud: int = _wire("u8", 0)
    has_gripper: int = _wire("u16", 0)
    front_sonar: int = _wire("u16", 0)
    rear_sonar: int = _wire("u8", 0)  # a byte, not two (MobileSim and ARIA agree)
    low_battery: int = _wire("u16", 0)
    rev_count: int = _wire("u16", 0)
    watchdog_ms: int = _wire("u16", 2000)
    normal_mpacs: int = _wire("u8", 0)
    stall_val: int = _wire("u16", 0)
    stall_count: int = _wire("u16", 0)
    joy_vel: int = _wire("u16", 0)
    joy_rot_vel: int = _wire("u16", 0)
    rot_vel_max: int = _wire("u16", 0)
    trans_vel_max: int = _wire("u16", 0)
    rot_accel: int = _wire("u16", 0)
    rot_decel: int = _wire("u16", 0)
    rot_kp: int = _wire("u16", 0)
    rot_kv: int = _wire("u16", 0)
    rot_ki: int = _wire("u16", 0)
    trans_accel: int = _wire("u16", 0)
    trans_decel: int = _wire("u16", 0)
    trans_kp: int = _wire("u16", 0)
    trans_kv: int = _wire("u16", 0)
    trans_ki: int = _wire("u16", 0)
    front_bumps: int = _wire("u8", 0)
    rear_bumps: int = _wire("u8", 0)
    has_charger: int = _wire("u8", 0)
    sonar_cycle: int = _wire("u8", 0)
    reset_baud: int = _wire("u8", 0)  # 2: the controller can switch host baud (HOSTBAUD)
    gyro_type: int = _wire("u8", 0)
    drift_factor: int = _wire("i16", 0)
    aux2_baud: int = _wire("u8", 0)
    aux3_baud: int = _wire("u8", 0)
    ticks_mm: int = _wire("u16", 0)
    shutdown_voltage: int = _wire("u16", 0)
    firmware_version: str = _wire("str", "")
    gyro_cw: int = _wire("u16", 0)
    gyro_ccw: int = _wire("u16", 0)
    kinematics_delay: int = _wire("u8", 0)
    lat_vel_top: int = _wire("u16", 0)
    lat_accel_top: int = _wire("u16", 0)
    lat_vel_max: int = _wire("u16", 0)
    lat_accel: int = _wire("u16", 0)
    lat_decel: int = _wire("u16", 0)
    powerbot_charge_threshold: int | None = _wire("u16", 0)
    pdb_port: int | None = _wire("u8", 0)
    gyro_rate_limit: int | None = _wire("u16", 0)
    high_temperature_shutdown: int | None = _wire("i8")
    power_bits: int | None = _wire("u16")
    battery_type: int | None = _wire("u8")
    state_of_charge_low: int | None = _wire("u16")
    state_of_charge_shutdown: int | None = _wire("u16")
    firmware_bootloader_version: str | None = _wire("str")
    config_flags: int | None = _wire("u32")
    gyro_fw_version: int | None = _wire("i16")


_CONFIG_FIELDS = _kinds(ConfigPacket)
_CONFIG_PACKER = _Packer(_CONFIG_FIELDS)


def encode_config(config: ConfigPacket) -> bytes:
    return frame(PacketType.CONFIG, _CONFIG_PACKER.present(config))


def decode_config(packet: Packet) -> ConfigPacket:
    """Decode a CONFIG packet; fields past the end of a short packet keep None (ARIA reads 0)."""
    values = _read_present(_Cursor(packet.data), _CONFIG_FIELDS)
    missing = {name: None for name, _ in _CONFIG_FIELDS if name not in values}
    return ConfigPacket(**{**missing, **values})


@dataclass(frozen=True)
class EncoderCounts:
    """The encoder packet (0x90): raw left and right wheel encoder counts."""

    left: int
    right: int


def encode_encoder(counts: EncoderCounts) -> bytes:
    return frame(PacketType.ENCODER, struct.pack("<ii", counts.left, counts.right))


# --- simulator extensions (MobileSim, AMRISim) ---------------------------------------------------------------

SIMSTAT_EVERY_SIP = 2  # SIM_STAT's argument: 0 stop, 1 send one now, 2 send one with every SIP


@dataclass(frozen=True)
class SimPose:
    """A SIM_SET_POSE argument or a SIMSTAT true pose: millimetres and whole degrees, as on the wire."""

    x_mm: int
    y_mm: int
    th_deg: int

    @classmethod
    def from_si(cls, x: float, y: float, theta: float) -> SimPose:
        """From metres and radians (rounded: the wire has 1 mm and 1 degree)."""
        return cls(int(round(x * 1000.0)), int(round(y * 1000.0)), int(round(math.degrees(theta))))

    def to_si(self) -> tuple[float, float, float]:
        """(x m, y m, theta rad in [-pi, pi))."""
        return self.x_mm / 1000.0, self.y_mm / 1000.0, wrap_angle(math.radians(self.th_deg))


def encode_sim_set_pose(pose: SimPose) -> bytes:
    """SIM_SET_POSE: one argument-type byte (0, as ARIA sends; the simulator skips it), then three
    int32 LE: x mm, y mm, th degrees. Not the 0x3B/0x1B sign-magnitude of ordinary int arguments."""
    return frame(Command.SIM_SET_POSE, b"\x00" + struct.pack("<iii", pose.x_mm, pose.y_mm, pose.th_deg))


def decode_sim_set_pose(data: bytes) -> SimPose:
    """The robot side of SIM_SET_POSE from the command's data bytes (type byte first, ignored)."""
    if len(data) < 13:
        raise CodecError(f"SIM_SET_POSE carries {len(data)} data bytes, needs 13 (type byte + 3 x int32)")
    return SimPose(*struct.unpack_from("<iii", data, 1))


class SimStat(NamedTuple):
    """The SIMSTAT packet (0x62): the simulator's timing and the robot's true pose. A named tuple, as `StandardSip`:
    the emulator makes one and the driver reads one each SIP cycle (a frozen dataclass pays a call per field)."""

    text1: Annotated[str, "str"] = ""  # empty in AMRISim ("compatibility with older versions")
    text2: Annotated[str, "str"] = ""
    flags: Annotated[int, "u32"] = 0  # bit 1: map has a geographic origin; bit 2: odometry error modelled
    sim_interval_ms: Annotated[int, "u16"] = 100
    real_interval_ms: Annotated[int, "u16"] = 100
    last_interval_ms: Annotated[int, "u16"] = 100
    x_mm: Annotated[int, "i32"] = 0  # true pose
    y_mm: Annotated[int, "i32"] = 0
    z_mm: Annotated[int, "i32"] = 0
    th_deg: Annotated[int, "i32"] = 0
    latitude_e7: Annotated[int, "i32"] = 0
    longitude_e7: Annotated[int, "i32"] = 0
    altitude_cm: Annotated[int, "i32"] = 0
    gps_dop_x100: Annotated[int, "i32"] = -1  # -1: no GPS
    odometry_error_x_e7: Annotated[int, "i32"] = 0  # 0 when not modelled
    odometry_error_y_e7: Annotated[int, "i32"] = 0
    odometry_error_th_e7: Annotated[int, "i32"] = 0

    @property
    def pose(self) -> SimPose:
        return SimPose(self.x_mm, self.y_mm, self.th_deg)


_SIMSTAT_FIELDS = _kinds(SimStat)
_SIMSTAT_PACKER = _Packer(_SIMSTAT_FIELDS)
_SIMSTAT_HEAD = _SIMSTAT_FIELDS[2:10]  # after the two strings, through th_deg: one struct
_SIMSTAT_HEAD_STRUCT = struct.Struct("<" + "".join(_FORMATS[kind][1] for _, kind in _SIMSTAT_HEAD))
# the optional fields after it, by how many the packet holds (each of one size: a shorter packet holds fewer)
_SIMSTAT_TAIL_SIZE = struct.calcsize(_FORMATS[_SIMSTAT_FIELDS[10][1]])
assert {struct.calcsize(_FORMATS[kind]) for _, kind in _SIMSTAT_FIELDS[10:]} == {_SIMSTAT_TAIL_SIZE}
_SIMSTAT_TAILS = [struct.Struct("<" + "".join(_FORMATS[kind][1] for _, kind in _SIMSTAT_FIELDS[10 : 10 + n]))
                  for n in range(len(_SIMSTAT_FIELDS) - 9)]


def encode_simstat(stat: SimStat) -> bytes:
    return frame(PacketType.SIMSTAT, _SIMSTAT_PACKER.present(stat))


def decode_simstat(packet: Packet) -> SimStat:
    """Decode a 0x62 packet; raises CodecError (with the byte offset) if it ends before the true pose."""
    if packet.id != PacketType.SIMSTAT:
        raise CodecError(f"packet 0x{packet.id:02X} is not a SIMSTAT")
    cur = _Cursor(packet.data)
    text1, text2 = cur.read("str"), cur.read("str")
    if cur.remaining < _SIMSTAT_HEAD_STRUCT.size:  # cut short: field by field, so that the error names where
        cur = _Cursor(packet.data)
        fields_read = {name: cur.read(kind) for name, kind in _SIMSTAT_FIELDS[:10]}
        return SimStat(**fields_read, **_read_present(cur, _SIMSTAT_FIELDS[10:]))
    head = _SIMSTAT_HEAD_STRUCT.unpack_from(packet.data, cur.pos)
    cur.pos += _SIMSTAT_HEAD_STRUCT.size
    tail = _SIMSTAT_TAILS[min(cur.remaining // _SIMSTAT_TAIL_SIZE, len(_SIMSTAT_TAILS) - 1)]  # whole fields present
    return SimStat(text1, text2, *head, *tail.unpack_from(packet.data, cur.pos))


# --- odometry counters -------------------------------------------------------------------------

POSITION_MODULUS = 1 << 15  # XPOS/YPOS carry 15 significant bits
ARIA_WRAP_WINDOW = 4096  # ARIA treats a raw step beyond +/-4096 as a wrap


def position_delta(new_raw: int, old_raw: int) -> int:
    """ARIA's unwrap of a 15-bit position counter step (`processMotorPacket`)."""
    d = (new_raw & 0x7FFF) - (old_raw & 0x7FFF)
    if d > ARIA_WRAP_WINDOW:
        d -= POSITION_MODULUS
    elif d < -ARIA_WRAP_WINDOW:
        d += POSITION_MODULUS
    return d


def heading_delta(new_th: int, old_th: int, units_per_rev: int = 4096) -> int:
    """Heading step in firmware units, taken the short way round."""
    half = units_per_rev // 2
    return (new_th - old_th + half) % units_per_rev - half
