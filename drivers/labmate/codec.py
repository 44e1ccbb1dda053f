"""Labmate wire codec: every byte of the platform's serial protocol, and nothing else.

TRC never published the Labmate's serial protocol, so NOVICE specifies its own,
protocol version 1, byte by byte in ``docs/protocols/labmate.md``. This module is
the only code that knows it: the frame layout, the CRC, the command and error
numbers, the integer encodings and units of every argument and reply. It does
no I/O. The driver (``drivers.labmate.driver``) reaches bytes only through the
API below (``encode_request``, ``FrameDecoder``, ``decode_reply``,
``reply_frame_size``, ``line_time_s`` and the message classes), so a user holding
TRC's manual replaces this one module and keeps the driver's transactions,
retransmission and reconnection logic. Encoding refuses any value that does not
fit its field with :class:`drivers.LimitViolation` (nothing out of range is
ever put on the wire); decoding raises only :class:`drivers.ProtocolError`, and
``FrameDecoder.feed`` never raises for any input bytes: it counts what it drops.
"""

from __future__ import annotations

import enum
import logging
import math
import struct
from dataclasses import dataclass
from typing import ClassVar, Self

from drivers import LimitViolation, ProtocolError

log = logging.getLogger(__name__)

PROTOCOL_VERSION = 1
BAUD = 9600
BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit

START = b"\xfa\xfb"  # start marker (two bytes, ARCOS style)
END = 0xFE  # end marker
REPLY_FLAG = 0x80  # ACK command byte = request command | REPLY_FLAG
NAK = 0xFF  # command byte of a negative acknowledgement

MIN_LEN = 2  # LEN counts SEQ + CMD + DATA
MAX_DATA = 32
MAX_LEN = MIN_LEN + MAX_DATA
OVERHEAD = 8  # START(2) LEN SEQ CMD CRC(2) END: frame bytes around the DATA

CRC_INIT = 0xFFFF
CRC_POLY = 0x1021
CRC_CHECK = 0x29B1  # CRC-16/CCITT-FALSE of b"123456789"


class Command(enum.IntEnum):
    """Host -> device command bytes."""

    HELLO = 0x01
    SET_GEOMETRY = 0x02
    SET_WATCHDOG = 0x03
    MOVE = 0x10
    TURN = 0x11
    SET_VELOCITY = 0x12
    STOP = 0x13
    CLEAR_FAULTS = 0x14
    GET_ODOMETRY = 0x20
    GET_STATUS = 0x21


class ErrorCode(enum.IntEnum):
    """Error codes a NAK carries."""

    BAD_LENGTH = 0x01
    UNKNOWN_COMMAND = 0x02
    OUT_OF_RANGE = 0x03
    FAULT_ACTIVE = 0x04
    INTERNAL = 0x05


ERROR_TEXT = {
    ErrorCode.BAD_LENGTH: "payload length wrong for the command",
    ErrorCode.UNKNOWN_COMMAND: "unknown command",
    ErrorCode.OUT_OF_RANGE: "argument out of range",
    ErrorCode.FAULT_ACTIVE: "a latched fault blocks motion (send CLEAR_FAULTS)",
    ErrorCode.INTERNAL: "internal firmware error",
}

# GET_STATUS fault bitmask: bit number -> fault name (the names the rig's model uses).
FAULT_BITS = {
    0: "watchdog",
    1: "bumper",
    2: "estop",
    3: "motor",
    4: "encoder",
    5: "low_battery",
    15: "other",
}

# GET_STATUS flags byte.
FLAG_MOVING = 0x01
FLAG_VELOCITY_MODE = 0x02
FLAG_WATCHDOG_ENABLED = 0x04


def _crc_table() -> tuple[int, ...]:
    table = []
    for high in range(256):
        crc = high << 8
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR."""
    crc = CRC_INIT
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[(crc >> 8) ^ byte]
    return crc


def frame_size(data_len: int) -> int:
    """Bytes on the wire of a frame carrying ``data_len`` DATA bytes."""
    return OVERHEAD + data_len


def line_time_s(n_bytes: int, baud: int = BAUD) -> float:
    """Seconds ``n_bytes`` take on the line (8N1: 10 bits a byte)."""
    return n_bytes * BITS_PER_BYTE / baud


# -- frames -------------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    """One frame as it travels, either direction: sequence number, command byte, DATA."""

    seq: int
    command: int
    payload: bytes = b""

    @property
    def is_nak(self) -> bool:
        return self.command == NAK

    @property
    def is_reply(self) -> bool:
        return self.command == NAK or bool(self.command & REPLY_FLAG)

    def encode(self) -> bytes:
        return encode_frame(self.seq, self.command, self.payload)


def encode_frame(seq: int, command: int, payload: bytes = b"") -> bytes:
    """The bytes of one frame. Raises LimitViolation if a header value or the DATA does not fit."""
    _check_int("frame", "seq", seq, 0, 255)
    _check_int("frame", "command", command, 0, 255)
    payload = bytes(payload)
    if len(payload) > MAX_DATA:
        raise LimitViolation(f"labmate frame: {len(payload)} DATA bytes exceed the maximum of {MAX_DATA}")
    body = bytes((MIN_LEN + len(payload), seq, command)) + payload
    crc = crc16(body)
    return START + body + bytes((crc & 0xFF, crc >> 8, END))


@dataclass(frozen=True)
class DecoderStats:
    frames: int = 0  # valid frames delivered
    crc_errors: int = 0  # complete candidates whose CRC did not match
    framing_errors: int = 0  # bad LEN, bad end marker, or a candidate abandoned for a later valid frame
    garbage_bytes: int = 0  # bytes dropped while resynchronising


class FrameDecoder:
    """Streaming frame decoder: feed it any bytes, get complete valid frames back.

    Resynchronisation: scan for the start marker; take LEN (2..34); once
    the whole candidate is buffered, check its end marker and CRC; on any
    failure drop ONE byte and scan again, so a real frame that began inside
    a damaged candidate is still found. While a candidate is incomplete, a
    complete valid frame starting at a later start marker wins over it (a
    damaged LEN claiming more bytes than were sent must not swallow the next
    frame). ``feed`` never raises: bad input is counted in ``stats``.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._frames = 0
        self._crc_errors = 0
        self._framing_errors = 0
        self._garbage = 0

    @property
    def stats(self) -> DecoderStats:
        return DecoderStats(self._frames, self._crc_errors, self._framing_errors, self._garbage)

    @property
    def buffered(self) -> int:
        """Bytes held while waiting for the rest of a candidate frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Drop any partial frame (counted as garbage); the counters are kept."""
        self._garbage += len(self._buf)
        self._buf.clear()

    def feed(self, data: bytes) -> list[Frame]:
        try:
            self._buf += data
        except TypeError:
            log.debug("FrameDecoder.feed ignored a %s (not bytes)", type(data).__name__)
            return []
        frames: list[Frame] = []
        while True:
            start = self._buf.find(START)
            if start < 0:
                # Keep a trailing first marker byte: its partner may be in the next read.
                keep = 1 if self._buf[-1:] == START[:1] else 0
                self._drop(len(self._buf) - keep)
                return frames
            if start:
                self._drop(start)
            if len(self._buf) < 3:
                return frames
            length = self._buf[2]
            if not MIN_LEN <= length <= MAX_LEN:
                self._framing_errors += 1
                self._drop(1)
                continue
            total = length + OVERHEAD - MIN_LEN
            if len(self._buf) < total:
                later = self._later_valid_frame()
                if later is None:
                    return frames
                self._framing_errors += 1
                self._drop(later)
                continue
            verdict = _check_candidate(self._buf, 0)
            if isinstance(verdict, Frame):
                del self._buf[:total]
                self._frames += 1
                frames.append(verdict)
                continue
            if verdict == "crc":
                self._crc_errors += 1
            else:
                self._framing_errors += 1
            self._drop(1)

    def _drop(self, count: int) -> None:
        if count > 0:
            del self._buf[:count]
            self._garbage += count

    def _later_valid_frame(self) -> int | None:
        position = self._buf.find(START, 1)
        while position > 0:
            if isinstance(_check_candidate(self._buf, position), Frame):
                return position
            position = self._buf.find(START, position + 1)
        return None


def _check_candidate(buf: bytearray, offset: int) -> Frame | str:
    """A Frame if a complete valid frame starts at ``offset``, else why not ('short', 'length', 'end', 'crc')."""
    if len(buf) - offset < 3:
        return "short"
    length = buf[offset + 2]
    if not MIN_LEN <= length <= MAX_LEN:
        return "length"
    total = length + OVERHEAD - MIN_LEN
    if len(buf) - offset < total:
        return "short"
    if buf[offset + total - 1] != END:
        return "end"
    body = bytes(buf[offset + 2 : offset + 3 + length])
    received = buf[offset + 3 + length] | (buf[offset + 4 + length] << 8)
    if crc16(body) != received:
        return "crc"
    return Frame(seq=body[1], command=body[2], payload=body[3:])


# -- messages -----------------------------------------------------------------

_FIELD_RANGE = {
    "B": (0, 0xFF),
    "H": (0, 0xFFFF),
    "h": (-0x8000, 0x7FFF),
    "I": (0, 0xFFFFFFFF),
    "i": (-0x80000000, 0x7FFFFFFF),
}


def _check_int(message: str, name: str, value: object, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise LimitViolation(f"labmate {message}.{name}: {value!r} is not an integer")
    if not low <= value <= high:
        raise LimitViolation(f"labmate {message}.{name}: {value} does not fit its field [{low}, {high}]")


def _scaled(message: str, name: str, value: float, scale: float) -> int:
    """Engineering units -> wire integer (rounded to nearest); the field check follows in the message."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise LimitViolation(f"labmate {message}.{name}: {value!r} is not a number") from None
    if not math.isfinite(number):
        raise LimitViolation(f"labmate {message}.{name}: {value!r} is not a finite number")
    return int(round(number * scale))


@dataclass(frozen=True)
class Message:
    """A payload (the DATA of a frame). ``LAYOUT`` lists (field, struct code) in wire order, LSB first."""

    COMMAND: ClassVar[int | None] = None  # request command byte (requests and their dedicated replies)
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = ()

    def __post_init__(self) -> None:
        for name, code in self.LAYOUT:
            low, high = _FIELD_RANGE[code]
            _check_int(type(self).__name__, name, getattr(self, name), low, high)

    @classmethod
    def size(cls) -> int:
        return struct.calcsize("<" + "".join(code for _, code in cls.LAYOUT))

    def encode(self) -> bytes:
        layout = "<" + "".join(code for _, code in self.LAYOUT)
        return struct.pack(layout, *(getattr(self, name) for name, _ in self.LAYOUT))

    @classmethod
    def decode(cls, payload: bytes) -> Self:
        try:
            data = bytes(payload)
        except TypeError:
            raise ProtocolError(f"labmate {cls.__name__} payload: {type(payload).__name__} is not bytes") from None
        expected = cls.size()
        if len(data) != expected:
            raise ProtocolError(f"labmate {cls.__name__} payload: expected {expected} bytes, got {len(data)}")
        values = struct.unpack("<" + "".join(code for _, code in cls.LAYOUT), data)
        return cls(*values)


# Requests (host -> device) ------------------------------------------------------


@dataclass(frozen=True)
class Hello(Message):
    """Start of a session: the device forgets its duplicate memory and reports its identity."""

    COMMAND: ClassVar[int] = Command.HELLO


@dataclass(frozen=True)
class SetGeometry(Message):
    """Firmware dead-reckoning geometry: encoder ticks per mm (1e-4 units) and wheelbase (0.1 mm)."""

    COMMAND: ClassVar[int] = Command.SET_GEOMETRY
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("ticks_per_mm_e4", "I"), ("wheelbase_tenth_mm", "I"))
    ticks_per_mm_e4: int
    wheelbase_tenth_mm: int

    @classmethod
    def from_units(cls, ticks_per_mm: float, wheelbase_mm: float) -> SetGeometry:
        return cls(
            _scaled("SetGeometry", "ticks_per_mm", ticks_per_mm, 1e4),
            _scaled("SetGeometry", "wheelbase_mm", wheelbase_mm, 10),
        )

    @property
    def ticks_per_mm(self) -> float:
        return self.ticks_per_mm_e4 / 1e4

    @property
    def wheelbase_mm(self) -> float:
        return self.wheelbase_tenth_mm / 10


@dataclass(frozen=True)
class SetWatchdog(Message):
    """Velocity-mode watchdog timeout in milliseconds; 0 disables it."""

    COMMAND: ClassVar[int] = Command.SET_WATCHDOG
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("timeout_ms", "H"),)
    timeout_ms: int

    @classmethod
    def from_seconds(cls, timeout_s: float) -> SetWatchdog:
        return cls(_scaled("SetWatchdog", "timeout_s", timeout_s, 1000))


@dataclass(frozen=True)
class Move(Message):
    """Drive straight: signed distance in 0.1 mm, speed in mm/s (> 0)."""

    COMMAND: ClassVar[int] = Command.MOVE
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("distance_tenth_mm", "i"), ("speed_mm_s", "H"))
    distance_tenth_mm: int
    speed_mm_s: int

    @classmethod
    def from_units(cls, distance_mm: float, speed_mm_s: float) -> Move:
        return cls(_scaled("Move", "distance_mm", distance_mm, 10), _scaled("Move", "speed_mm_s", speed_mm_s, 1))

    @property
    def distance_mm(self) -> float:
        return self.distance_tenth_mm / 10


@dataclass(frozen=True)
class Turn(Message):
    """Turn in place: signed angle in 0.01 deg (counter-clockwise positive), rate in 0.01 deg/s (> 0)."""

    COMMAND: ClassVar[int] = Command.TURN
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("angle_centideg", "i"), ("rate_centideg_s", "H"))
    angle_centideg: int
    rate_centideg_s: int

    @classmethod
    def from_units(cls, angle_deg: float, rate_deg_s: float) -> Turn:
        return cls(_scaled("Turn", "angle_deg", angle_deg, 100), _scaled("Turn", "rate_deg_s", rate_deg_s, 100))

    @property
    def angle_deg(self) -> float:
        return self.angle_centideg / 100

    @property
    def rate_deg_s(self) -> float:
        return self.rate_centideg_s / 100


@dataclass(frozen=True)
class SetVelocity(Message):
    """Continuous motion: linear mm/s and angular 0.01 deg/s, both signed; guarded by the watchdog."""

    COMMAND: ClassVar[int] = Command.SET_VELOCITY
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("linear_mm_s", "h"), ("angular_centideg_s", "h"))
    linear_mm_s: int
    angular_centideg_s: int

    @classmethod
    def from_units(cls, linear_mm_s: float, angular_deg_s: float) -> SetVelocity:
        return cls(
            _scaled("SetVelocity", "linear_mm_s", linear_mm_s, 1),
            _scaled("SetVelocity", "angular_deg_s", angular_deg_s, 100),
        )

    @property
    def angular_deg_s(self) -> float:
        return self.angular_centideg_s / 100


@dataclass(frozen=True)
class Stop(Message):
    COMMAND: ClassVar[int] = Command.STOP


@dataclass(frozen=True)
class ClearFaults(Message):
    COMMAND: ClassVar[int] = Command.CLEAR_FAULTS


@dataclass(frozen=True)
class GetOdometry(Message):
    COMMAND: ClassVar[int] = Command.GET_ODOMETRY


@dataclass(frozen=True)
class GetStatus(Message):
    COMMAND: ClassVar[int] = Command.GET_STATUS


# Replies (device -> host) ---------------------------------------------------------


@dataclass(frozen=True)
class Ack(Message):
    """An ACK without data (SET_GEOMETRY, SET_WATCHDOG, SET_VELOCITY, STOP, CLEAR_FAULTS)."""


@dataclass(frozen=True)
class HelloReply(Message):
    COMMAND: ClassVar[int] = Command.HELLO
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (
        ("protocol_version", "B"),
        ("firmware_version", "H"),
        ("max_linear_mm_s", "H"),
        ("max_angular_centideg_s", "H"),
    )
    protocol_version: int
    firmware_version: int
    max_linear_mm_s: int
    max_angular_centideg_s: int

    @property
    def max_angular_deg_s(self) -> float:
        return self.max_angular_centideg_s / 100


@dataclass(frozen=True)
class MotionReply(Message):
    """ACK of MOVE / TURN: the motion's planned duration in device (robot) milliseconds."""

    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("duration_ms", "I"),)
    duration_ms: int


@dataclass(frozen=True)
class OdometryReply(Message):
    COMMAND: ClassVar[int] = Command.GET_ODOMETRY
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (
        ("x_tenth_mm", "i"),
        ("y_tenth_mm", "i"),
        ("heading_e4_rad", "i"),
        ("timestamp_ms", "I"),
    )
    x_tenth_mm: int
    y_tenth_mm: int
    heading_e4_rad: int
    timestamp_ms: int

    @property
    def x_mm(self) -> float:
        return self.x_tenth_mm / 10

    @property
    def y_mm(self) -> float:
        return self.y_tenth_mm / 10

    @property
    def heading_rad(self) -> float:
        return self.heading_e4_rad / 1e4

    @property
    def timestamp_s(self) -> float:
        return self.timestamp_ms / 1000


@dataclass(frozen=True)
class StatusReply(Message):
    COMMAND: ClassVar[int] = Command.GET_STATUS
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (
        ("flags", "B"),
        ("faults", "H"),
        ("battery_mv", "H"),
        ("ticks_left", "i"),
        ("ticks_right", "i"),
    )
    flags: int
    faults: int
    battery_mv: int
    ticks_left: int
    ticks_right: int

    @property
    def moving(self) -> bool:
        return bool(self.flags & FLAG_MOVING)

    @property
    def velocity_mode(self) -> bool:
        return bool(self.flags & FLAG_VELOCITY_MODE)

    @property
    def watchdog_enabled(self) -> bool:
        return bool(self.flags & FLAG_WATCHDOG_ENABLED)

    @property
    def fault_names(self) -> tuple[str, ...]:
        return fault_names(self.faults)


@dataclass(frozen=True)
class Nak(Message):
    """Negative acknowledgement: the refused command byte, an ErrorCode, the 1-based argument (0: none)."""

    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = (("command", "B"), ("code", "B"), ("argument", "B"))
    command: int
    code: int
    argument: int = 0

    def describe(self) -> str:
        try:
            command_name = Command(self.command).name
        except ValueError:
            command_name = f"command 0x{self.command:02X}"
        try:
            code_name = ErrorCode(self.code).name
            text = f"{command_name} refused: {code_name}, {ERROR_TEXT[ErrorCode(self.code)]}"
        except ValueError:
            text = f"{command_name} refused: unknown error code {self.code}"
        if self.argument:
            request = REQUEST_TYPES.get(self.command)
            layout = request.LAYOUT if request is not None else ()
            name = layout[self.argument - 1][0] if self.argument <= len(layout) else "?"
            text += f" (argument {self.argument}: {name})"
        return text


def fault_names(bitmask: int) -> tuple[str, ...]:
    """Fault bitmask -> names, lowest bit first; reserved bits come out as 'bitN'."""
    return tuple(FAULT_BITS.get(bit, f"bit{bit}") for bit in range(16) if bitmask >> bit & 1)


def fault_bitmask(names: set[str] | tuple[str, ...] | list[str]) -> int:
    """Fault names -> bitmask; names without a bit of their own set the 'other' bit."""
    by_name = {name: bit for bit, name in FAULT_BITS.items()}
    mask = 0
    for name in names:
        mask |= 1 << by_name.get(name, 15)
    return mask


REQUEST_TYPES: dict[int, type[Message]] = {
    Command.HELLO: Hello,
    Command.SET_GEOMETRY: SetGeometry,
    Command.SET_WATCHDOG: SetWatchdog,
    Command.MOVE: Move,
    Command.TURN: Turn,
    Command.SET_VELOCITY: SetVelocity,
    Command.STOP: Stop,
    Command.CLEAR_FAULTS: ClearFaults,
    Command.GET_ODOMETRY: GetOdometry,
    Command.GET_STATUS: GetStatus,
}

REPLY_TYPES: dict[int, type[HelloReply | Ack | MotionReply | OdometryReply | StatusReply]] = {
    Command.HELLO: HelloReply,
    Command.SET_GEOMETRY: Ack,
    Command.SET_WATCHDOG: Ack,
    Command.MOVE: MotionReply,
    Command.TURN: MotionReply,
    Command.SET_VELOCITY: Ack,
    Command.STOP: Ack,
    Command.CLEAR_FAULTS: Ack,
    Command.GET_ODOMETRY: OdometryReply,
    Command.GET_STATUS: StatusReply,
}

Reply = HelloReply | Ack | MotionReply | OdometryReply | StatusReply | Nak


def encode_request(seq: int, request: Message) -> bytes:
    """The frame of one host request. Raises LimitViolation if anything does not fit."""
    if request.COMMAND is None or REQUEST_TYPES.get(request.COMMAND) is not type(request):
        raise LimitViolation(f"labmate: {type(request).__name__} is not a request message")
    return encode_frame(seq, request.COMMAND, request.encode())


def decode_request(frame: Frame) -> Message:
    """Device side: the request message a frame carries (ProtocolError if unknown or malformed)."""
    request_type = REQUEST_TYPES.get(frame.command)
    if request_type is None:
        raise ProtocolError(f"labmate: unknown command byte 0x{frame.command:02X}")
    return request_type.decode(frame.payload)


def encode_reply(seq: int, request_command: int, reply: Message) -> bytes:
    """Device side: the frame answering ``request_command`` (an ACK with data, or a Nak)."""
    if isinstance(reply, Nak):
        return encode_frame(seq, NAK, reply.encode())
    expected = REPLY_TYPES.get(request_command)
    if expected is None or type(reply) is not expected:
        raise LimitViolation(f"labmate: {type(reply).__name__} does not answer command 0x{request_command:02X}")
    return encode_frame(seq, request_command | REPLY_FLAG, reply.encode())


def decode_reply(request_command: int, frame: Frame) -> Reply:
    """The reply a frame carries for ``request_command``: its ACK message, or a Nak."""
    if frame.command == NAK:
        return Nak.decode(frame.payload)
    reply_type = REPLY_TYPES.get(request_command)
    if reply_type is None:
        raise ProtocolError(f"labmate: no reply is defined for command 0x{request_command:02X}")
    if frame.command != request_command | REPLY_FLAG:
        raise ProtocolError(
            f"labmate: reply command byte 0x{frame.command:02X} does not answer "
            f"command 0x{request_command:02X} (expected 0x{request_command | REPLY_FLAG:02X} or NAK)"
        )
    return reply_type.decode(frame.payload)


def reply_frame_size(request_command: int) -> int:
    """Bytes of the longest valid reply frame to ``request_command`` (its ACK or a NAK)."""
    reply_type = REPLY_TYPES.get(request_command, Ack)
    return frame_size(max(reply_type.size(), Nak.size()))


__all__ = [
    "BAUD",
    "CRC_CHECK",
    "END",
    "ERROR_TEXT",
    "FAULT_BITS",
    "NAK",
    "PROTOCOL_VERSION",
    "REPLY_FLAG",
    "REPLY_TYPES",
    "REQUEST_TYPES",
    "START",
    "Ack",
    "ClearFaults",
    "Command",
    "DecoderStats",
    "ErrorCode",
    "Frame",
    "FrameDecoder",
    "GetOdometry",
    "GetStatus",
    "Hello",
    "HelloReply",
    "Message",
    "MotionReply",
    "Move",
    "Nak",
    "OdometryReply",
    "Reply",
    "SetGeometry",
    "SetVelocity",
    "SetWatchdog",
    "StatusReply",
    "Stop",
    "Turn",
    "crc16",
    "decode_reply",
    "decode_request",
    "encode_frame",
    "encode_reply",
    "encode_request",
    "fault_bitmask",
    "fault_names",
    "frame_size",
    "line_time_s",
    "reply_frame_size",
]
