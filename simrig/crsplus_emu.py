"""The rig's CRS Plus arm controller: a RAPL-II terminal on a PTY, in front of an ArmModel.

This module owns the controller side of ``docs/protocols/crsplus.md``: its
receiver (one character per ``char_service_s``; characters arriving faster are
lost and counted), echo and line editing, the command parser and reply
formatter, the controller state that is not physics (help mode, last error,
the latched collision stop that refuses motion until ``CLEAR``)
and the blocking behaviour of motion commands (no echo, input discarded except
Ctrl-C or a blind ``HALT`` line, prompt only once the ArmModel has settled).
It is an independent implementation written from the protocol document: it
imports nothing from ``drivers`` on purpose, so a shared misunderstanding
cannot hide in a shared codec. Counters (``chars_dropped_overrun``,
``commands_executed``, ``motions_started`` ...) are the tests' ground truth, and so is
``halt_receipts``: when (``time.monotonic()``, CLOCK_MONOTONIC, comparable across processes)
and how (``ctrl-c`` or ``HALT``, ``idle`` or during a ``motion``) each of the last halts was
received, for e-stop latency benchmarks (served by the rig's control interface as ``GET /wire``).
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence

from simrig.clock import SimClock
from simrig.models import ArmModel
from simrig.pty_link import PtyLink

log = logging.getLogger(__name__)

# -- the dialect, duplicated from docs/protocols/crsplus.md on purpose ------------
CR, LF, BS, DEL, BEL = 0x0D, 0x0A, 0x08, 0x7F, 0x07
CTRL_C, CTRL_U = 0x03, 0x15
PROMPT = b">>"
MAX_LINE = 72
JOINTS = 5
PULSES_PER_DEGREE = (364, 364, 364, 254, 227)
UPPER_ARM_MM, FOREARM_MM, WRIST_TO_TIP_MM = 254.0, 254.0, 160.0
HELP_HINT = "TYPE HELP FOR A LIST OF COMMANDS."
CONTINUOUS_PERIOD_S = 0.2  # wall seconds between rows of W1/W3/W5: meant for a person
_SEND_PIECE = 8  # bytes written between looks at the receiver
RECEIPTS_KEPT = 32  # halt receipts remembered (newest last)
MOTIONS_KEPT = 100_000  # motion targets remembered (motion_log)

ERROR_TEXT = {
    12: "COMMAND ERROR",
    13: "ARGUMENT ERROR",
    14: "VALUE OUT OF RANGE",
    20: "JOINT LIMIT",
    21: "NOT HOMED",
    22: "AXIS LIMP",
    23: "MOTION HALTED",
    24: "ALREADY HOMED",
    25: "COLLISION STOP",
}
E_COMMAND, E_ARGUMENT, E_RANGE, E_LIMIT, E_NOT_HOMED, E_LIMP, E_HALTED, E_HOMED, E_COLLISION = (
    12, 13, 14, 20, 21, 22, 23, 24, 25,
)
# The arm model's latched faults and the error each reports (docs/protocols/crsplus.md 5.1).
FAULT_ERRORS = {"collision": E_COLLISION}

_NUMBER = re.compile(r"[+-]?\d+(?:\.\d+)?")
_INTEGER = re.compile(r"[+-]?\d+")


class _Refused(Exception):
    """A command ended in an error line with this code."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def world_pose(joints_deg: Sequence[float]) -> tuple[float, float, float, float, float]:
    """Forward kinematics with the nominal geometry: (X, Y, Z mm, pitch, roll deg)."""
    waist, shoulder, elbow, pitch, roll = joints_deg
    a1 = math.radians(shoulder)
    a2 = math.radians(shoulder + elbow)
    a3 = math.radians(shoulder + elbow + pitch)
    reach = UPPER_ARM_MM * math.cos(a1) + FOREARM_MM * math.cos(a2) + WRIST_TO_TIP_MM * math.cos(a3)
    z = UPPER_ARM_MM * math.sin(a1) + FOREARM_MM * math.sin(a2) + WRIST_TO_TIP_MM * math.sin(a3)
    w = math.radians(waist)
    return reach * math.cos(w), reach * math.sin(w), z, shoulder + elbow + pitch, roll


def _two(value: float) -> str:
    return f"{value:.2f}"


class CrsPlusEmulator:
    """A CRS Plus controller serving ``link`` and driving ``arm``.

    One thread (``crsplus-emu``) reads the link, models the receiver, echoes,
    edits the line and executes commands. ``close()`` stops and joins it; the
    link belongs to the rig and is not closed here.
    """

    def __init__(self, link: PtyLink, arm: ArmModel, clock: SimClock, char_service_s: float = 0.0016) -> None:
        if not char_service_s >= 0:
            raise ValueError(f"char_service_s must be >= 0, got {char_service_s!r}")
        self.link = link
        self.arm = arm
        self.clock = clock
        self.char_service_s = float(char_service_s)
        # Ground truth for tests.
        self.chars_received = 0
        self.chars_dropped_overrun = 0
        self.commands_executed: Counter[str] = Counter()
        self.motions_started = 0
        # The target of every motion started (degrees, joints 1..5): the ground truth for
        # "no wrong motion".
        self.motion_log: deque[tuple[float, ...]] = deque(maxlen=MOTIONS_KEPT)
        self.halts = 0
        self.halt_receipts: deque[tuple[float, str]] = deque(maxlen=RECEIPTS_KEPT)
        self._receipts_lock = threading.Lock()
        self.help_mode = True
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: deque[int] = deque()
        self._busy_until = 0.0
        self._generation = link.generation
        self._line = bytearray()
        self._handlers: dict[str, Callable[[list[str]], list[str]]] = {
            "NOHELP": self._cmd_nohelp,
            "HELP": self._cmd_help,
            "HOME": self._cmd_home,
            "READY": self._cmd_ready,
            "MA": self._cmd_ma,
            "MI": self._cmd_mi,
            "JOINT": self._cmd_joint,
            "SPEED": self._cmd_speed,
            "OPEN": self._cmd_open,
            "CLOSE": self._cmd_close,
            "GRIP": self._cmd_grip,
            "HALT": self._cmd_halt,
            "LIMP": self._cmd_limp,
            "NOLIMP": self._cmd_nolimp,
            "W0": self._cmd_w0,
            "W2": self._cmd_w2,
            "W1": self._cmd_w1,
            "W3": self._cmd_w3,
            "W5": self._cmd_w5,
            "STATUS": self._cmd_status,
            "CLEAR": self._cmd_clear,
        }

    # -- lifecycle ---------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self._thread = threading.Thread(target=self._run, name="crsplus-emu", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            if self._thread.is_alive():
                log.error("crsplus emulator thread did not stop")
            self._thread = None

    def _run(self) -> None:
        log.debug("crsplus emulator serving %s", self.link.link_path)
        while not self._stop.is_set():
            try:
                byte = self._next_char(0.05)
                if byte is not None:
                    self._on_char(byte)
            except Exception:  # keep serving: one bad command must not kill the controller
                log.exception("crsplus emulator: unexpected error")
                time.sleep(0.01)

    def _note_halt(self, how: str) -> None:
        with self._receipts_lock:
            self.halt_receipts.append((time.monotonic(), how))

    def wire_receipts(self) -> dict[str, list[dict[str, float | str]]]:
        """``{"halt": [{"t": time.monotonic(), "how": ...}, ...]}``, oldest first."""
        with self._receipts_lock:
            return {"halt": [{"t": t, "how": how} for t, how in self.halt_receipts]}

    # -- receiver ------------------------------------------------------------
    def _check_generation(self) -> None:
        if self.link.generation != self._generation:
            # Cable replugged: whatever was half-typed is gone with the old line.
            self._generation = self.link.generation
            self._pending.clear()
            self._line.clear()
            self._busy_until = 0.0
            log.debug("crsplus emulator: link replugged, line state reset")

    def _receive(self, timeout: float) -> None:
        """Move what the link delivered into the receive queue, dropping overrun characters."""
        for byte, arrival in self.link.read(timeout):
            self.chars_received += 1
            if arrival < self._busy_until:
                self.chars_dropped_overrun += 1
                continue
            self._busy_until = arrival + self.char_service_s
            self._pending.append(byte)

    def _next_char(self, timeout: float) -> int | None:
        """The next character the receiver accepted, or None after ``timeout``."""
        self._check_generation()
        if not self._pending:
            self._receive(timeout)
        if self._pending:
            return self._pending.popleft()
        return None

    # -- output --------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        # A few characters at a time, looking at the receiver in between: a real
        # UART receives while it transmits, and PtyLink stamps a byte with the
        # time it is read, so reading only after a long reply would make keys
        # typed during it look like a burst. (Eight at a time: PtyLink's own
        # pacing step; smaller pieces stretch the line with sleep overshoot.)
        for index in range(0, len(data), _SEND_PIECE):
            self.link.write(data[index : index + _SEND_PIECE])
            self._receive(0.0)

    def _echo(self, data: bytes) -> None:
        # PtyLink hands bytes to the host at once and only then waits out their
        # line time; hold the echo back one character time so the host sees it
        # when a real wire would have delivered it, and its next character
        # cannot arrive sooner than a real echo round trip allows.
        time.sleep(self.link.byte_time)
        self._send(data)

    def _prompt(self) -> None:
        self._send(PROMPT)

    # -- idle character handling -----------------------------------------------
    def _on_char(self, byte: int) -> None:
        if byte == LF:
            return
        if byte == CR:
            self._echo(b"\r\n")
            line = bytes(self._line)
            self._line.clear()
            self._execute(line)
        elif byte in (BS, DEL):
            if self._line:
                self._line.pop()
                self._echo(b"\b \b")
            else:
                self._echo(bytes([BEL]))
        elif byte == CTRL_U:
            self._line.clear()
            self._echo(b"^U\r\n")
            self._prompt()
        elif byte == CTRL_C:
            self._note_halt("ctrl-c idle")
            self._line.clear()
            # Only a moving arm is halted: a host repeating Ctrl-C until it sees the prompt can
            # send one more after the motion's halt, and halting a still arm again (a new
            # settling of nothing) is not what the controller does.
            if self.arm.moving():
                self.arm.halt()
            self._echo(b"^C\r\n")
            self._prompt()
        elif 0x20 <= byte < 0x7F:
            if len(self._line) >= MAX_LINE:
                self._echo(bytes([BEL]))
            else:
                self._line.append(byte)
                self._echo(bytes([byte]))
        else:
            self._echo(bytes([BEL]))

    # -- command execution ----------------------------------------------------------
    def _execute(self, raw: bytes) -> None:
        text = raw.decode("ascii", "replace").strip().upper()
        if not text:
            self._prompt()
            return
        verb, _, rest = text.partition(" ")
        args = [a for a in re.split(r"[,\s]+", rest.strip()) if a]
        self.commands_executed[verb] += 1
        handler = self._handlers.get(verb)
        code = 0
        lines: list[str] = []
        try:
            if handler is None:
                raise _Refused(E_COMMAND)
            lines = handler(args)
        except _Refused as refused:
            code = refused.code
            lines = [f"{code:03d}-{ERROR_TEXT[code]}."]
            if self.help_mode:
                lines.append(HELP_HINT)
        if verb != "STATUS":
            self.arm.last_error = code
        log.debug("crsplus emulator: %r -> %s", text, code or "ok")
        out = "".join(f"{line}\r\n" for line in lines).encode("ascii")
        self._send(out + PROMPT)

    # -- argument helpers ---------------------------------------------------------------
    @staticmethod
    def _no_args(args: list[str]) -> None:
        if args:
            raise _Refused(E_ARGUMENT)

    @staticmethod
    def _numbers(args: list[str], count: int) -> list[float]:
        if len(args) != count or not all(_NUMBER.fullmatch(a) for a in args):
            raise _Refused(E_ARGUMENT)
        return [float(a) for a in args]

    @staticmethod
    def _joint_number(token: str) -> int:
        if not _INTEGER.fullmatch(token):
            raise _Refused(E_ARGUMENT)
        joint = int(token)
        if not 1 <= joint <= JOINTS:
            raise _Refused(E_RANGE)
        return joint

    # -- motion ------------------------------------------------------------------------------
    def _check_fault(self) -> None:
        """A latched fault (a collision stop) refuses every motion until CLEAR."""
        fault = self.arm.fault
        if fault is not None:
            raise _Refused(FAULT_ERRORS.get(fault, E_COLLISION))

    def _move(self, target: list[float]) -> list[str]:
        self._check_fault()
        if not self.arm.homed:
            raise _Refused(E_NOT_HOMED)
        if any(self.arm.limp):
            raise _Refused(E_LIMP)
        for angle, (low, high) in zip(target, self.arm.params.limits_deg):
            if not low <= angle <= high:
                raise _Refused(E_LIMIT)
        self.arm.move_to(target)
        self.motions_started += 1
        self.motion_log.append(tuple(float(a) for a in target))
        halted = self._await_settle(self.arm.time_to_settle, self.arm.halt)
        self._check_fault()  # the arm stopped where it touched
        if halted:
            raise _Refused(E_HALTED)
        return []

    def _freeze_gripper(self) -> None:
        self.arm.grip(self.arm.gripper_command_mm())

    def _await_settle(self, time_to_settle: Callable[[], float], halt: Callable[[], None]) -> bool:
        """Wait (in wall time) until the motion has settled; True if it was halted.

        Input keeps being read so that Ctrl-C or a blind ``HALT`` line can stop
        the motion; everything else is discarded, without echo.
        """
        halted = False
        blind_line = bytearray()
        while not self._stop.is_set():
            remaining = time_to_settle()
            if remaining <= 0:
                break
            byte = self._next_char(min(self.clock.to_wall(remaining), 0.02))
            if byte is None:
                continue
            if byte == CTRL_C:
                stop_now = True
                self._note_halt("ctrl-c motion")
            elif byte == CR:
                stop_now = bytes(blind_line).strip().upper() == b"HALT"
                blind_line.clear()
                if stop_now:
                    self._note_halt("HALT motion")
            elif 0x20 <= byte < 0x7F:
                stop_now = False
                if len(blind_line) < MAX_LINE:
                    blind_line.append(byte)
            else:
                stop_now = False
                if byte != LF:
                    blind_line.clear()
            if stop_now and not halted:
                # Once only: halting again would restart the settling (and the wait for a
                # frame of it), so a host repeating Ctrl-C until the prompt would never get it.
                halt()
                self.halts += 1
                halted = True
        return halted

    def _cmd_ma(self, args: list[str]) -> list[str]:
        return self._move(self._numbers(args, JOINTS))

    def _cmd_mi(self, args: list[str]) -> list[str]:
        deltas = self._numbers(args, JOINTS)
        return self._move([c + d for c, d in zip(self.arm.commanded_deg(), deltas)])

    def _cmd_joint(self, args: list[str]) -> list[str]:
        if len(args) != 2:
            raise _Refused(E_ARGUMENT)
        joint = self._joint_number(args[0])
        (delta,) = self._numbers(args[1:], 1)
        target = self.arm.commanded_deg()
        target[joint - 1] += delta
        return self._move(target)

    def _cmd_ready(self, args: list[str]) -> list[str]:
        self._no_args(args)
        return self._move(list(self.arm.params.ready_deg))

    def _grip_to(self, width_mm: float) -> list[str]:
        self._check_fault()
        self.arm.grip(width_mm)
        if self._await_settle(self.arm.gripper_time_to_settle, self._freeze_gripper):
            raise _Refused(E_HALTED)
        return []

    def _cmd_open(self, args: list[str]) -> list[str]:
        self._no_args(args)
        return self._grip_to(self.arm.params.gripper_max_mm)

    def _cmd_close(self, args: list[str]) -> list[str]:
        self._no_args(args)
        return self._grip_to(0.0)

    def _cmd_grip(self, args: list[str]) -> list[str]:
        (width,) = self._numbers(args, 1)
        if not 0.0 <= width <= self.arm.params.gripper_max_mm:
            raise _Refused(E_RANGE)
        return self._grip_to(width)

    def _cmd_clear(self, args: list[str]) -> list[str]:
        """Acknowledge a latched fault: motion is enabled again (no motion; nothing to clear is fine)."""
        self._no_args(args)
        self.arm.clear_faults()
        return []

    def _cmd_halt(self, args: list[str]) -> list[str]:
        self._no_args(args)
        self._note_halt("HALT idle")
        self.arm.halt()
        self.halts += 1
        return []

    # -- settings ---------------------------------------------------------------------------
    def _cmd_nohelp(self, args: list[str]) -> list[str]:
        self._no_args(args)
        self.help_mode = False
        return []

    def _cmd_help(self, args: list[str]) -> list[str]:
        self._no_args(args)
        return sorted(self._handlers)

    def _cmd_home(self, args: list[str]) -> list[str]:
        self._no_args(args)
        if self.arm.homed:
            raise _Refused(E_HOMED)
        self.arm.homed = True
        return []

    def _cmd_speed(self, args: list[str]) -> list[str]:
        if not args:
            return [f"SPEED {self.arm.speed_pct:03d}"]
        if len(args) != 1 or not _INTEGER.fullmatch(args[0]):
            raise _Refused(E_ARGUMENT)
        pct = int(args[0])
        if not 1 <= pct <= 100:
            raise _Refused(E_RANGE)
        self.arm.speed_pct = pct
        return []

    def _set_limp(self, args: list[str], limp: bool) -> list[str]:
        if len(args) > 1:
            raise _Refused(E_ARGUMENT)
        joints = [self._joint_number(args[0])] if args else list(range(1, JOINTS + 1))
        for joint in joints:
            self.arm.limp[joint - 1] = limp
        return []

    def _cmd_limp(self, args: list[str]) -> list[str]:
        return self._set_limp(args, True)

    def _cmd_nolimp(self, args: list[str]) -> list[str]:
        return self._set_limp(args, False)

    # -- reports -------------------------------------------------------------------------------
    @staticmethod
    def _rows(pulses: list[int], joints: list[float]) -> list[str]:
        world = world_pose(joints)
        return [
            "PULSES " + " ".join(str(p) for p in pulses),
            "JOINTS " + " ".join(_two(j) for j in joints),
            "WORLD " + " ".join(_two(w) for w in world),
        ]

    def _commanded_rows(self) -> list[str]:
        commanded = self.arm.commanded_deg()
        pulses = [int(round(c * ppd)) for c, ppd in zip(commanded, PULSES_PER_DEGREE)]
        return self._rows(pulses, commanded)

    def _actual_rows(self) -> list[str]:
        pulses = [int(round(e * ppd)) for e, ppd in zip(self.arm.encoder_deg(), PULSES_PER_DEGREE)]
        return self._rows(pulses, [p / ppd for p, ppd in zip(pulses, PULSES_PER_DEGREE)])

    def _cmd_w0(self, args: list[str]) -> list[str]:
        self._no_args(args)
        return self._commanded_rows()

    def _cmd_w2(self, args: list[str]) -> list[str]:
        self._no_args(args)
        return self._actual_rows()

    def _continuous(self, row: Callable[[], str]) -> list[str]:
        while not self._stop.is_set():
            self._send(f"{row()}\r\n".encode("ascii"))
            deadline = time.monotonic() + CONTINUOUS_PERIOD_S
            while (left := deadline - time.monotonic()) > 0:
                if self._next_char(left) is not None:
                    return []  # the key that stopped the listing is consumed
                if self._stop.is_set():
                    return []
        return []

    def _cmd_w1(self, args: list[str]) -> list[str]:
        self._no_args(args)
        return self._continuous(lambda: self._commanded_rows()[1])

    def _cmd_w3(self, args: list[str]) -> list[str]:
        self._no_args(args)
        return self._continuous(lambda: self._actual_rows()[1])

    def _cmd_w5(self, args: list[str]) -> list[str]:
        self._no_args(args)
        return self._continuous(lambda: self._actual_rows()[2])

    def _cmd_status(self, args: list[str]) -> list[str]:
        self._no_args(args)
        arm = self.arm
        done = "Y" if arm.settled() and arm.gripper_time_to_settle() <= 0 else "N"
        limp = "".join("Y" if flag else "N" for flag in arm.limp)
        fault = arm.fault
        error = arm.last_error if fault is None else FAULT_ERRORS.get(fault, E_COLLISION)
        return [
            (f"ERROR {error:03d} SPEED {arm.speed_pct:03d} HOMED {'Y' if arm.homed else 'N'} "
             f"DONE {done * JOINTS} LIMP {limp}")
        ]


__all__ = ["ERROR_TEXT", "E_COLLISION", "PULSES_PER_DEGREE", "CrsPlusEmulator", "world_pose"]
