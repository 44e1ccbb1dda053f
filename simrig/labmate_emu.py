"""The Labmate platform's firmware, emulated on the rig's PTY line (protocol version 1).

``LabmateEmulator`` is written from ``docs/protocols/labmate.md`` and shares no
code or constants with ``drivers/`` (its receiver, CRC and field layouts are its
own, duplicated from the document on purpose), so a mistake in the driver's
codec shows up as a failed exchange instead of being mirrored. It owns the
device side of the protocol: a byte-at-a-time receiver with resynchronisation
and an inter-byte gap rule, duplicate suppression by sequence number (the last
executed request and its reply are remembered, a repeat is answered from memory
and never executed again), firmware limits answered with NAKs, and the
velocity watchdog, timed on the WALL clock because it guards the line, whose
bytes take real time at any sim time scale. Motion itself is
``simrig.models.BaseModel``; this module only turns frames into model calls and
model state into replies. Its counters are the tests' ground truth, and so is
``stop_receipts``: the host-monotonic time (``time.monotonic()``, CLOCK_MONOTONIC, comparable
across processes) at which each of the last STOP frames had fully arrived, for e-stop latency
benchmarks (served by the rig's control interface as ``GET /wire``).
"""

from __future__ import annotations

import binascii
import collections
import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from simrig.clock import SimClock
from simrig.models import BaseModel
from simrig.pty_link import PtyLink

log = logging.getLogger(__name__)

# -- the protocol, as docs/protocols/labmate.md states it ---------------------------
START_1, START_2, END_MARK = 0xFA, 0xFB, 0xFE
LEN_MIN, LEN_MAX = 2, 34  # LEN = SEQ + CMD + DATA
ACK_BIT = 0x80
NAK_BYTE = 0xFF
PROTOCOL_VERSION = 1
FIRMWARE_VERSION = 0x0100
INTER_BYTE_GAP_S = 0.020  # a partial frame older than this (between two of its bytes) is abandoned

HELLO, SET_GEOMETRY, SET_WATCHDOG = 0x01, 0x02, 0x03
MOVE, TURN, SET_VELOCITY, STOP, CLEAR_FAULTS = 0x10, 0x11, 0x12, 0x13, 0x14
GET_ODOMETRY, GET_STATUS = 0x20, 0x21
COMMAND_NAMES = {
    HELLO: "HELLO", SET_GEOMETRY: "SET_GEOMETRY", SET_WATCHDOG: "SET_WATCHDOG", MOVE: "MOVE", TURN: "TURN",
    SET_VELOCITY: "SET_VELOCITY", STOP: "STOP", CLEAR_FAULTS: "CLEAR_FAULTS",
    GET_ODOMETRY: "GET_ODOMETRY", GET_STATUS: "GET_STATUS",
}
# Request DATA layouts (little-endian).
REQUEST_LAYOUT = {
    HELLO: "", SET_GEOMETRY: "<II", SET_WATCHDOG: "<H", MOVE: "<iH", TURN: "<iH", SET_VELOCITY: "<hh",
    STOP: "", CLEAR_FAULTS: "", GET_ODOMETRY: "", GET_STATUS: "",
}

ERR_BAD_LENGTH, ERR_UNKNOWN_COMMAND, ERR_OUT_OF_RANGE, ERR_FAULT_ACTIVE, ERR_INTERNAL = 1, 2, 3, 4, 5
ERROR_NAMES = {1: "BAD_LENGTH", 2: "UNKNOWN_COMMAND", 3: "OUT_OF_RANGE", 4: "FAULT_ACTIVE", 5: "INTERNAL"}

FAULT_BIT = {"watchdog": 0, "bumper": 1, "estop": 2, "motor": 3, "encoder": 4, "low_battery": 5}
OTHER_FAULT_BIT = 15
LOW_BATTERY_V = 22.0
FLAG_MOVING, FLAG_VELOCITY, FLAG_WATCHDOG_ON = 0x01, 0x02, 0x04

# Firmware argument ranges (the speed limits come from BaseParams).
MAX_DISTANCE_TENTH_MM = 1_000_000  # 100 m
MAX_ANGLE_CENTIDEG = 360_000  # ten turns
MAX_WATCHDOG_MS = 60_000
TICKS_E4_RANGE = (1_000, 10_000_000)  # 0.1 .. 1000 ticks/mm
WHEELBASE_TENTH_MM_RANGE = (500, 20_000)  # 50 .. 2000 mm
POWER_UP_WATCHDOG_MS = 1000

POLL_S = 0.005  # receive loop period: the watchdog's resolution
RECEIPTS_KEPT = 32  # STOP receipt times remembered (newest last)
MOTIONS_KEPT = 100_000  # motions remembered (motion_log)


def crc_ccitt_false(data: bytes) -> int:
    # binascii.crc_hqx is the CCITT polynomial 0x1021 without reflection; init 0xFFFF makes it CCITT-FALSE.
    return binascii.crc_hqx(data, 0xFFFF)


def build_frame(seq: int, command: int, data: bytes = b"") -> bytes:
    body = bytes((len(data) + 2, seq, command)) + data
    crc = crc_ccitt_false(body)
    return bytes((START_1, START_2)) + body + struct.pack("<H", crc) + bytes((END_MARK,))


@dataclass
class ReceivedFrame:
    seq: int
    command: int
    data: bytes
    last_byte_at: float  # modelled arrival time of the end marker (host monotonic clock)


class FrameReceiver:
    """Byte-at-a-time receiver: hunt START, read LEN, collect, check END and CRC.

    A rejected candidate gives back all its bytes but the first, which are
    scanned again (a frame that began inside a damaged one is not lost). A
    candidate whose next byte comes more than ``INTER_BYTE_GAP_S`` after the
    previous one is rejected the same way: a host sends a frame in one burst.
    """

    def __init__(self) -> None:
        self.crc_errors = 0
        self.framing_errors = 0
        self.noise_bytes = 0
        self._candidate: list[tuple[int, float]] = []

    def reset(self) -> None:
        self.noise_bytes += len(self._candidate)
        self._candidate = []

    def push(self, byte: int, arrival: float) -> list[ReceivedFrame]:
        completed: list[ReceivedFrame] = []
        work = collections.deque([(byte, arrival)])
        while work:
            value, when = work.popleft()
            candidate = self._candidate
            if candidate and when - candidate[-1][1] > INTER_BYTE_GAP_S:
                self.framing_errors += 1
                work.appendleft((value, when))
                self._give_back(work)
                continue
            if not candidate:
                if value == START_1:
                    candidate.append((value, when))
                else:
                    self.noise_bytes += 1
                continue
            if len(candidate) == 1:
                if value == START_2:
                    candidate.append((value, when))
                elif value == START_1:
                    self.noise_bytes += 1
                    self._candidate = [(value, when)]
                else:
                    self.noise_bytes += 2
                    self._candidate = []
                continue
            candidate.append((value, when))
            if len(candidate) == 3:
                if not LEN_MIN <= value <= LEN_MAX:
                    self.framing_errors += 1
                    self._give_back(work)
                continue
            if len(candidate) < candidate[2][0] + 6:
                continue
            raw = bytes(b for b, _ in candidate)
            length = raw[2]
            if raw[-1] != END_MARK:
                self.framing_errors += 1
                self._give_back(work)
            elif crc_ccitt_false(raw[2 : 3 + length]) != raw[3 + length] | raw[4 + length] << 8:
                self.crc_errors += 1
                self._give_back(work)
            else:
                completed.append(ReceivedFrame(raw[3], raw[4], raw[5 : 3 + length], when))
                self._candidate = []
        return completed

    def _give_back(self, work: collections.deque) -> None:
        rest = self._candidate[1:]
        self.noise_bytes += 1
        self._candidate = []
        work.extendleft(reversed(rest))


class _Refusal(Exception):
    def __init__(self, code: int, argument: int = 0) -> None:
        super().__init__(ERROR_NAMES.get(code, str(code)))
        self.code = code
        self.argument = argument


@dataclass
class EmulatorCounters:
    """Snapshot of the emulator's ground-truth counters."""

    bytes_received: int = 0
    frames_ok: int = 0
    crc_errors: int = 0
    framing_errors: int = 0
    duplicates_suppressed: int = 0
    replies_sent: int = 0
    watchdog_trips: int = 0
    commands_received: dict[str, int] = field(default_factory=dict)
    commands_executed: dict[str, int] = field(default_factory=dict)
    naks_sent: dict[str, int] = field(default_factory=dict)


class LabmateEmulator:
    """The platform's controller on ``link``, driving ``base``. ``start()`` it, ``close()`` it."""

    def __init__(self, link: PtyLink, base: BaseModel, clock: SimClock) -> None:
        self.link = link
        self.base = base
        self.clock = clock
        self.receiver = FrameReceiver()
        self.watchdog_s = POWER_UP_WATCHDOG_MS / 1000.0
        self.bytes_received = 0
        self.frames_ok = 0
        self.duplicates_suppressed = 0
        self.replies_sent = 0
        self.watchdog_trips = 0
        self.commands_received: collections.Counter[str] = collections.Counter()
        self.commands_executed: collections.Counter[str] = collections.Counter()
        self.naks_sent: collections.Counter[str] = collections.Counter()
        # When each recent STOP frame (repeats included) had fully arrived: time.monotonic().
        self.stop_receipts: collections.deque[float] = collections.deque(maxlen=RECEIPTS_KEPT)
        # Every motion the platform carried out, as the host would have asked for it: ("move",
        # mm), ("turn", deg), ("velocity", mm/s, deg/s). The ground truth for "no wrong motion".
        self.motion_log: collections.deque[tuple[Any, ...]] = collections.deque(maxlen=MOTIONS_KEPT)
        self._memory: tuple[int, int, bytes, bytes] | None = None  # seq, command, data, reply frame
        self._last_valid_frame = time.monotonic()
        self._generation = link.generation
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._handlers: dict[int, Callable[..., bytes]] = {
            HELLO: self._hello, SET_GEOMETRY: self._set_geometry, SET_WATCHDOG: self._set_watchdog,
            MOVE: self._move, TURN: self._turn, SET_VELOCITY: self._set_velocity, STOP: self._stop,
            CLEAR_FAULTS: self._clear_faults, GET_ODOMETRY: self._odometry, GET_STATUS: self._status,
        }

    @property
    def crc_errors(self) -> int:
        return self.receiver.crc_errors

    # -- lifecycle -------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("LabmateEmulator already started")
        self._last_valid_frame = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="labmate-emu", daemon=False)
        self._thread.start()

    def close(self) -> None:
        """Stop and join the firmware thread (the link belongs to the rig and stays open)."""
        self._stopping.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join()

    def counters(self) -> EmulatorCounters:
        with self._lock:
            return EmulatorCounters(
                bytes_received=self.bytes_received,
                frames_ok=self.frames_ok,
                crc_errors=self.receiver.crc_errors,
                framing_errors=self.receiver.framing_errors,
                duplicates_suppressed=self.duplicates_suppressed,
                replies_sent=self.replies_sent,
                watchdog_trips=self.watchdog_trips,
                commands_received=dict(self.commands_received),
                commands_executed=dict(self.commands_executed),
                naks_sent=dict(self.naks_sent),
            )

    def wire_receipts(self) -> dict[str, list[float]]:
        """``{"stop": [...]}``: time.monotonic() of the recent STOP frames' arrival, oldest first."""
        with self._lock:
            return {"stop": list(self.stop_receipts)}

    # -- receive loop ----------------------------------------------------------------
    def _run(self) -> None:
        log.debug("labmate emulator running on %s", self.link.link_path)
        while not self._stopping.is_set():
            try:
                if self.link.generation != self._generation:
                    # Replugged: whatever half frame we held came from the old cable.
                    self._generation = self.link.generation
                    self.receiver.reset()
                for byte, arrival in self.link.read(POLL_S):
                    with self._lock:
                        self.bytes_received += 1
                        frames = self.receiver.push(byte, arrival)
                    for frame in frames:
                        self._answer(frame)
                self._check_watchdog()
            except Exception:  # the firmware must keep running whatever one frame did
                log.exception("labmate emulator: error in the receive loop")
                self._stopping.wait(POLL_S)
        log.debug("labmate emulator stopped")

    def _answer(self, frame: ReceivedFrame) -> None:
        # Act once the frame has fully arrived on the modelled wire, not when the PTY delivered it.
        delay = frame.last_byte_at - time.monotonic()
        if delay > 0:
            self._stopping.wait(delay)
        with self._lock:
            self._last_valid_frame = time.monotonic()
            if frame.command == STOP:
                self.stop_receipts.append(self._last_valid_frame)
            self.frames_ok += 1
            name = COMMAND_NAMES.get(frame.command, f"0x{frame.command:02X}")
            self.commands_received[name] += 1
            memory = self._memory
            if frame.command == HELLO:
                self._memory = None
                reply = self._execute(frame, name)
            elif memory is not None and memory[:3] == (frame.seq, frame.command, frame.data):
                self.duplicates_suppressed += 1
                reply = memory[3]
                log.debug("labmate emulator: duplicate %s seq %d answered from memory", name, frame.seq)
            else:
                reply = self._execute(frame, name)
                self._memory = (frame.seq, frame.command, frame.data, reply)
            self.replies_sent += 1
        self.link.write(reply)

    def _execute(self, frame: ReceivedFrame, name: str) -> bytes:
        handler = self._handlers.get(frame.command)
        try:
            if handler is None:
                raise _Refusal(ERR_UNKNOWN_COMMAND)
            layout = REQUEST_LAYOUT[frame.command]
            if len(frame.data) != struct.calcsize(layout or "<"):
                raise _Refusal(ERR_BAD_LENGTH)
            arguments = struct.unpack(layout, frame.data) if layout else ()
            data = handler(*arguments)
        except _Refusal as refusal:
            self.naks_sent[ERROR_NAMES.get(refusal.code, str(refusal.code))] += 1
            return build_frame(frame.seq, NAK_BYTE, bytes((frame.command, refusal.code, refusal.argument)))
        except Exception:
            log.exception("labmate emulator: %s failed", name)
            self.naks_sent["INTERNAL"] += 1
            return build_frame(frame.seq, NAK_BYTE, bytes((frame.command, ERR_INTERNAL, 0)))
        self.commands_executed[name] += 1
        return build_frame(frame.seq, frame.command | ACK_BIT, data)

    def _check_watchdog(self) -> None:
        if self.watchdog_s <= 0:
            return
        if time.monotonic() - self._last_valid_frame > self.watchdog_s and self.base.in_velocity_mode():
            self.base.fault_stop("watchdog")
            with self._lock:
                self.watchdog_trips += 1
            log.info("labmate emulator: watchdog (%.3f s without a frame) stopped the platform", self.watchdog_s)

    # -- commands ------------------------------------------------------------------------
    def _hello(self) -> bytes:
        params = self.base.params
        return struct.pack(
            "<BHHH", PROTOCOL_VERSION, FIRMWARE_VERSION,
            min(0xFFFF, int(params.max_linear_mm_s)), min(0xFFFF, int(round(params.max_angular_deg_s * 100))),
        )

    def _set_geometry(self, ticks_e4: int, wheelbase_tenth_mm: int) -> bytes:
        _in_range(ticks_e4, *TICKS_E4_RANGE, argument=1)
        _in_range(wheelbase_tenth_mm, *WHEELBASE_TENTH_MM_RANGE, argument=2)
        self.base.configure(ticks_e4 / 1e4, wheelbase_tenth_mm / 10.0)
        return b""

    def _set_watchdog(self, timeout_ms: int) -> bytes:
        _in_range(timeout_ms, 0, MAX_WATCHDOG_MS, argument=1)
        self.watchdog_s = timeout_ms / 1000.0
        return b""

    def _move(self, distance_tenth_mm: int, speed_mm_s: int) -> bytes:
        _in_range(distance_tenth_mm, -MAX_DISTANCE_TENTH_MM, MAX_DISTANCE_TENTH_MM, argument=1)
        _in_range(speed_mm_s, 1, self.base.params.max_linear_mm_s, argument=2)
        self._motion_allowed()
        duration = self.base.move(distance_tenth_mm / 10.0, float(speed_mm_s))
        self.motion_log.append(("move", distance_tenth_mm / 10.0))
        return struct.pack("<I", min(0xFFFFFFFF, int(math.ceil(duration * 1000))))

    def _turn(self, angle_centideg: int, rate_centideg_s: int) -> bytes:
        _in_range(angle_centideg, -MAX_ANGLE_CENTIDEG, MAX_ANGLE_CENTIDEG, argument=1)
        _in_range(rate_centideg_s, 1, self.base.params.max_angular_deg_s * 100, argument=2)
        self._motion_allowed()
        duration = self.base.turn(math.radians(angle_centideg / 100.0), math.radians(rate_centideg_s / 100.0))
        self.motion_log.append(("turn", angle_centideg / 100.0))
        return struct.pack("<I", min(0xFFFFFFFF, int(math.ceil(duration * 1000))))

    def _set_velocity(self, linear_mm_s: int, angular_centideg_s: int) -> bytes:
        max_linear = self.base.params.max_linear_mm_s
        max_angular = self.base.params.max_angular_deg_s * 100
        _in_range(linear_mm_s, -max_linear, max_linear, argument=1)
        _in_range(angular_centideg_s, -max_angular, max_angular, argument=2)
        self._motion_allowed()
        self.base.set_velocity(float(linear_mm_s), math.radians(angular_centideg_s / 100.0))
        self.motion_log.append(("velocity", float(linear_mm_s), angular_centideg_s / 100.0))
        return b""

    def _stop(self) -> bytes:
        self.base.stop()
        return b""

    def _clear_faults(self) -> bytes:
        self.base.clear_faults()
        return b""

    def _odometry(self) -> bytes:
        x, y, heading, t = self.base.odometry()
        return struct.pack(
            "<iiiI", _saturate_i32(x * 10), _saturate_i32(y * 10), _saturate_i32(heading * 1e4),
            int(t * 1000) % (1 << 32),
        )

    def _status(self) -> bytes:
        base = self.base
        flags = 0
        if base.moving():
            flags |= FLAG_MOVING
        if base.in_velocity_mode():
            flags |= FLAG_VELOCITY
        if self.watchdog_s > 0:
            flags |= FLAG_WATCHDOG_ON
        faults = 0
        for name in set(base.faults):
            faults |= 1 << FAULT_BIT.get(name, OTHER_FAULT_BIT)
        battery_v = base.battery_v()
        if battery_v < LOW_BATTERY_V:
            faults |= 1 << FAULT_BIT["low_battery"]
        left, right = base.encoder_ticks()
        millivolts = max(0, min(0xFFFF, int(round(battery_v * 1000))))
        return struct.pack("<BHHii", flags, faults, millivolts, _wrap_i32(left), _wrap_i32(right))

    def _motion_allowed(self) -> None:
        """Latched faults block motion; a WATCHDOG trip alone is cleared by the next motion command."""
        faults = set(self.base.faults)
        if faults - {"watchdog"}:
            raise _Refusal(ERR_FAULT_ACTIVE)
        if faults:
            self.base.clear_faults()


def _in_range(value: int, low: float, high: float, argument: int) -> None:
    if not low <= value <= high:
        raise _Refusal(ERR_OUT_OF_RANGE, argument)


def _saturate_i32(value: float) -> int:
    return max(-(1 << 31), min((1 << 31) - 1, int(round(value))))


def _wrap_i32(value: int) -> int:
    return (value + (1 << 31)) % (1 << 32) - (1 << 31)


__all__ = ["EmulatorCounters", "FrameReceiver", "LabmateEmulator", "build_frame", "crc_ccitt_false"]
