"""The serial protocol between the robot host and the Arduino Nano: codec only, no I/O.

Wire format (``docs/serial-protocol.md`` is the specification; ``firmware/src/protocol.*`` is the
C++ twin of this module and both are tested against the same golden frames)::

    frame   = 0x00 COBS(packet) 0x00
    packet  = type:u8  seq:u8  len:u8  body:len bytes  crc:u16 (little endian)
    crc     = CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over type, seq, len and body

COBS removes every zero byte from the packet, so 0x00 only ever appears as the frame delimiter:
after garbage, a lost byte or a duplicated byte the parser throws the broken frame away (length
or CRC mismatch) and is back in sync at the next 0x00. Each frame also starts with a delimiter
(empty frames are ignored), so line noise before a frame cannot merge into it. Nothing longer than ``MAX_PACKET`` is
buffered, so a stream without zeros cannot grow memory (the Nano has 2 KiB of RAM).

Body fields are little endian; floats are IEEE-754 binary32 (AVR ``float``). Every message type
is a frozen dataclass below whose fields carry their wire types (``U8`` ... ``F32``), so the
struct layout is read from the fields; ``MESSAGES`` maps type ids to classes (an explicit registry).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field, fields
from typing import Annotated, ClassVar, get_type_hints

from common.counters import Counters

PROTOCOL_VERSION = 1
MAX_BODY = 40
MAX_PACKET = 3 + MAX_BODY + 2  # header + body + crc
MAX_FRAME = MAX_PACKET + MAX_PACKET // 254 + 1  # longest COBS block between delimiters


class ProtocolError(Exception):
    """A packet that cannot be turned into a message (bad CRC, bad length, unknown type...)."""


class UnknownType(ProtocolError):
    """A well-formed packet whose type id this side does not know."""

    def __init__(self, type_id: int, seq: int):
        super().__init__(f"unknown message type 0x{type_id:02x} (seq {seq})")
        self.type_id = type_id
        self.seq = seq


class BadBody(ProtocolError):
    """A packet of a known type whose body has the wrong size or out-of-range fields."""


# ----------------------------------------------------------------------------- enums


class Primitive(enum.IntEnum):
    """Motion primitives the firmware executes. Pitch primitives are for bench use: while one runs
    the PID is paused, afterwards the PID brings the pitch back to its setpoint."""

    STOP = 0
    UP = 1
    DOWN = 2
    LEFT = 3
    RIGHT = 4
    PITCH_OUT = 5
    PITCH_IN = 6


class AckCode(enum.IntEnum):
    OK = 0
    DUPLICATE = 1     # action id already seen in this host session: not executed again
    BUSY = 2          # another action is running
    ESTOP = 3         # e-stop is latched
    BAD_ARG = 4       # a field is out of range
    UNKNOWN_TYPE = 5  # the type id is not known to the firmware


class ActionState(enum.IntEnum):
    UNKNOWN = 0  # the firmware never received this id (since its boot / this host session)
    RUNNING = 1
    DONE = 2
    FAILED = 3


class FailReason(enum.IntEnum):
    NONE = 0
    STOPPED = 1
    ESTOP = 2
    WATCHDOG = 3
    TOF_LOST = 4
    STALL = 5


class Mode(enum.IntEnum):
    IDLE = 0      # host alive, no action: PID holds the pitch
    ACTION = 1    # an action runs
    ESTOP = 2     # e-stop latched: all motors off
    WATCHDOG = 3  # no host packet for longer than the watchdog: all motors off


class FaultCode(enum.IntEnum):
    WATCHDOG = 1
    TOF_INVALID = 2
    ESTOP = 3
    STALL = 4
    BOOT = 5
    TOF_IMPLAUSIBLE = 6  # a reading nearer than the stem can move held for 500 ms (detail: 0.1 mm)


class StateFlags(enum.IntFlag):
    PID_ACTIVE = 1
    TOF_VALID = 2
    PID_SATURATED = 4
    ESTOP_LATCHED = 8
    TOF_HELD = 16  # the last reading was implausible: the pitch command is held, not chased


TOF_INVALID = 0xFFFF  # distance field value for "no reading" (out of range, occluded)
TOF_UNITS_PER_M = 10000  # the distance field counts 0.1 mm

# ----------------------------------------------------------------------------- checksums, COBS


def _make_crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE; ``crc16(b"123456789") == 0x29B1``."""
    for b in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


def cobs_encode(data: bytes | bytearray) -> bytes:
    """Consistent Overhead Byte Stuffing: the result has no zero byte (delimiter not included)."""
    out = bytearray(b"\x00")
    code_idx, code = 0, 1
    for b in data:
        if b == 0:
            out[code_idx] = code
            code_idx, code = len(out), 1
            out.append(0)
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_idx] = code
                code_idx, code = len(out), 1
                out.append(0)
    out[code_idx] = code
    return bytes(out)


def cobs_decode(data: bytes | bytearray) -> bytes:
    """Inverse of ``cobs_encode``; raises ``ProtocolError`` on a malformed block."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ProtocolError("zero byte inside a COBS block")
        end = i + code
        if end > n:
            raise ProtocolError("COBS block overruns the frame")
        chunk = data[i + 1:end]
        if 0 in chunk:
            raise ProtocolError("zero byte inside a COBS block")
        out += chunk
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# ----------------------------------------------------------------------------- messages


#: Wire types of body fields: the annotation of a field names its struct code, so a message's
#: layout is its fields in order and cannot drift from them.
U8 = Annotated[int, "B"]
U16 = Annotated[int, "H"]
U32 = Annotated[int, "I"]
I16 = Annotated[int, "h"]
F32 = Annotated[float, "f"]


@dataclass(frozen=True)
class Message:
    """Base of all messages. ``TYPE`` is the wire id, ``FORMAT`` the struct layout of the body
    (derived from the fields' wire types by ``message``)."""

    TYPE: ClassVar[int] = -1
    FORMAT: ClassVar[str] = "<"
    _STRUCT: ClassVar[struct.Struct] = struct.Struct("<")
    _FLOATS: ClassVar[tuple[str, ...]] = ()

    def pack_body(self) -> bytes:
        return self._STRUCT.pack(*(getattr(self, f.name) for f in fields(self)))

    @classmethod
    def unpack_body(cls, body: bytes) -> "Message":
        if len(body) != cls._STRUCT.size:
            raise BadBody(f"{cls.__name__}: body of {len(body)} bytes, expected {cls._STRUCT.size}")
        return cls(*cls._STRUCT.unpack(body))


def message(type_id: int):
    """Class decorator: a frozen dataclass with wire id ``type_id`` whose body layout is read from
    its fields' wire types (``U8``, ``U16``, ``U32``, ``I16``, ``F32``)."""

    def wrap(cls: type[Message]) -> type[Message]:
        cls = dataclass(frozen=True)(cls)
        hints = get_type_hints(cls, include_extras=True)
        codes = [hints[f.name].__metadata__[0] for f in fields(cls)]
        cls.TYPE = type_id
        cls.FORMAT = "<" + "".join(codes)
        cls._STRUCT = struct.Struct(cls.FORMAT)
        cls._FLOATS = tuple(f.name for f, c in zip(fields(cls), codes) if c == "f")
        return cls

    return wrap


# Host -> Nano ---------------------------------------------------------------


@message(0x01)
class Hello(Message):
    """Opens (or re-opens) a host session. A new ``session`` clears the firmware's action-id
    memory; the same one after a reconnect keeps it, so a re-sent id is still caught."""

    protocol: U8 = PROTOCOL_VERSION
    session: U32 = 0


@message(0x02)
class Heartbeat(Message):
    """Keeps the firmware watchdog fed. Any valid host packet does, this one carries nothing else."""

    host_ms: U32 = 0


@message(0x03)
class ActionCmd(Message):
    """A timed motion: ``effort`` in permille of full motor command, ``duration_ms`` of motion."""

    id: U32 = 0
    primitive: U8 = Primitive.STOP
    effort: U16 = 0
    duration_ms: U16 = 0


@message(0x04)
class Stop(Message):
    """Ends the running action now (it fails with reason STOPPED); the PID keeps holding."""


@message(0x05)
class EStop(Message):
    """``engage=1`` latches the e-stop (every motor off, PID off), ``engage=0`` releases it."""

    engage: U8 = 1


@message(0x06)
class SetParams(Message):
    """PID gains (PWM counts per mm, per 90 Hz tick), ToF setpoint in mm, flags bit0 = PID on."""

    kp: F32 = 20.0
    ki: F32 = 0.1
    kd: F32 = 5.0
    setpoint_mm: F32 = 20.0
    flags: U8 = 1


@message(0x07)
class QueryAction(Message):
    """Asks for the state of one action id; answered by an ``ActionEvent``."""

    id: U32 = 0


# Nano -> host ---------------------------------------------------------------


#: HelloReply flags: an e-stop still latched in the Nano; the last reset was its hardware watchdog
HELLO_ESTOP_LATCHED = 1
HELLO_WATCHDOG_RESET = 2


@message(0x81)
class HelloReply(Message):
    """``boot_id`` changes at every firmware reset: if it changed, the Nano forgot everything."""

    protocol: U8 = PROTOCOL_VERSION
    fw_major: U8 = 0
    fw_minor: U8 = 0
    boot_id: U32 = 0
    flags: U8 = 0
    session: U32 = 0


@message(0x82)
class Ack(Message):
    """Answer to every host command except heartbeats: which packet, and the verdict."""

    ref_type: U8 = 0
    ref_seq: U8 = 0
    code: U8 = AckCode.OK
    action_id: U32 = 0


@message(0x83)
class ActionEvent(Message):
    """Where an action stands: sent when it starts and ends, and in answer to ``QueryAction``."""

    id: U32 = 0
    state: U8 = ActionState.UNKNOWN
    reason: U8 = FailReason.NONE
    elapsed_ms: U16 = 0


@message(0x84)
class Tof(Message):
    """One VL6180X reading, ``distance`` in 0.1 mm, ``TOF_INVALID`` when there is none."""

    t_ms: U32 = 0
    distance: U16 = TOF_INVALID
    status: U8 = 0

    @property
    def distance_mm(self) -> float | None:
        return None if self.distance == TOF_INVALID else self.distance * 1000.0 / TOF_UNITS_PER_M


@message(0x85)
class State(Message):
    """Motor and PID state: motors in permille (upper-left, upper-right, lower-left, lower-right)."""

    t_ms: U32 = 0
    mode: U8 = Mode.WATCHDOG
    flags: U8 = 0
    action_id: U32 = 0
    m0: I16 = 0
    m1: I16 = 0
    m2: I16 = 0
    m3: I16 = 0
    pid_out: I16 = 0
    pid_error_mm: F32 = 0.0
    pid_integral: F32 = 0.0
    setpoint_mm: F32 = 0.0

    @property
    def motors(self) -> tuple[int, int, int, int]:
        return (self.m0, self.m1, self.m2, self.m3)


@message(0x86)
class Fault(Message):
    """A fault the firmware met (``FaultCode``), with a code-specific ``detail``."""

    t_ms: U32 = 0
    code: U8 = 0
    detail: U16 = 0


MESSAGES: dict[int, type[Message]] = {
    cls.TYPE: cls
    for cls in (Hello, Heartbeat, ActionCmd, Stop, EStop, SetParams, QueryAction,
                HelloReply, Ack, ActionEvent, Tof, State, Fault)
}
HOST_TO_NANO = frozenset(t for t in MESSAGES if t < 0x80)
NANO_TO_HOST = frozenset(t for t in MESSAGES if t >= 0x80)

for _cls in MESSAGES.values():  # guard the size limit at import, not in the field
    assert struct.calcsize(_cls.FORMAT) <= MAX_BODY, _cls

# ----------------------------------------------------------------------------- packets


@dataclass(frozen=True)
class RawPacket:
    """A packet that passed COBS, length and CRC checks; its body is not decoded yet."""

    type: int
    seq: int
    body: bytes


@dataclass(frozen=True)
class Packet:
    seq: int
    msg: Message


def encode_packet(type_id: int, seq: int, body: bytes) -> bytes:
    """One wire frame (COBS block + delimiter) for an arbitrary type id and body."""
    if not 0 <= type_id <= 0xFF or not 0 <= seq <= 0xFF:
        raise ValueError("type and seq must fit in a byte")
    if len(body) > MAX_BODY:
        raise ValueError(f"body of {len(body)} bytes is longer than {MAX_BODY}")
    head = bytes((type_id, seq, len(body))) + body
    return b"\x00" + cobs_encode(head + struct.pack("<H", crc16(head))) + b"\x00"


def encode(msg: Message, seq: int) -> bytes:
    """One wire frame for ``msg``; ``seq`` wraps at 256."""
    _check_fields(msg)
    return encode_packet(msg.TYPE, seq & 0xFF, msg.pack_body())


def _not_finite(msg: Message) -> str | None:
    """The first float field of ``msg`` that is NaN or infinite (the firmware would act on it)."""
    return next((n for n in msg._FLOATS if not math.isfinite(getattr(msg, n))), None)


def _check_fields(msg: Message) -> None:
    name = _not_finite(msg)
    if name is not None:
        raise ValueError(f"{type(msg).__name__}.{name} must be finite, got {getattr(msg, name)}")


def decode_packet(block: bytes | bytearray) -> RawPacket:
    """Decode one COBS block (without the delimiter) into a checked ``RawPacket``."""
    data = cobs_decode(block)
    if len(data) < 5:
        raise ProtocolError(f"packet of {len(data)} bytes is shorter than a header and CRC")
    if len(data) > MAX_PACKET:
        raise ProtocolError(f"packet of {len(data)} bytes is longer than {MAX_PACKET}")
    type_id, seq, length = data[0], data[1], data[2]
    if length != len(data) - 5:
        raise ProtocolError(f"length field {length} but {len(data) - 5} body bytes")
    (crc,) = struct.unpack_from("<H", data, len(data) - 2)
    if crc != crc16(data[:-2]):
        raise ProtocolError("CRC mismatch")
    return RawPacket(type_id, seq, bytes(data[3:-2]))


def decode_message(raw: RawPacket) -> Message:
    """Turn a checked packet into its message; ``UnknownType`` / ``BadBody`` when it cannot."""
    cls = MESSAGES.get(raw.type)
    if cls is None:
        raise UnknownType(raw.type, raw.seq)
    msg = cls.unpack_body(raw.body)
    name = _not_finite(msg)
    if name is not None:
        raise BadBody(f"{cls.__name__}.{name} is not finite")
    return msg


class ParserStats(Counters):
    """Packets decoded into messages; COBS, length or CRC failures (``bad_frames``); unknown types;
    bad bodies; and ``overflows``, runs of bytes longer than a frame without a delimiter."""

    NAMES = ("frames", "bad_frames", "unknown_types", "bad_bodies", "overflows")


@dataclass
class FrameParser:
    """Incremental parser: feed it any chunk of bytes, get the packets it completes.

    It never raises on input and never holds more than ``MAX_FRAME`` bytes. Errors are counted in
    ``stats``; ``feed_raw`` also returns packets of unknown type so the firmware side can reject
    them with an ``Ack``.
    """

    stats: ParserStats = field(default_factory=ParserStats)
    _buf: bytearray = field(default_factory=bytearray)
    _discarding: bool = False

    def feed_raw(self, data: bytes | bytearray | memoryview) -> list[RawPacket]:
        out: list[RawPacket] = []
        for b in bytes(data):
            if b == 0:
                if self._discarding:
                    self._discarding = False
                elif self._buf:
                    try:
                        out.append(decode_packet(self._buf))
                    except ProtocolError as exc:
                        self.stats.error("bad_frames", exc)
                self._buf.clear()
            elif not self._discarding:
                if len(self._buf) >= MAX_FRAME:
                    self.stats.error("overflows", "frame longer than MAX_FRAME")
                    self._buf.clear()
                    self._discarding = True
                else:
                    self._buf.append(b)
        return out

    def feed(self, data: bytes | bytearray | memoryview) -> list[Packet]:
        packets: list[Packet] = []
        for raw in self.feed_raw(data):
            try:
                packets.append(Packet(raw.seq, decode_message(raw)))
                self.stats.frames += 1
            except UnknownType as exc:
                self.stats.error("unknown_types", exc)
            except BadBody as exc:
                self.stats.error("bad_bodies", exc)
        return packets


class SeqCounter:
    """8-bit rolling sequence numbers for outgoing packets."""

    def __init__(self, start: int = 0):
        self._next = start & 0xFF

    def __call__(self) -> int:
        seq = self._next
        self._next = (self._next + 1) & 0xFF
        return seq
