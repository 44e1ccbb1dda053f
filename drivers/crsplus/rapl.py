"""RAPL-II codec for the CRS Plus controller: command formatting and reply parsing, no I/O.

This module owns the host side of ``docs/protocols/crsplus.md``: the control
characters and prompt, the text of every command (numbers with fixed decimals;
non-finite or unformattable values are refused with LimitViolation before they
can reach a wire), the framing of a reply, and parsers for error lines, the
W0/W2 position rows (cross-checked against each other: PULSES against JOINTS,
WORLD against the forward kinematics), the STATUS line and the SPEED report.
Every parser raises only :class:`drivers.ProtocolError`, naming what was wrong.
A user with CRS's manual for a real controller swaps this module and the doc.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

from drivers import LimitViolation, ProtocolError
from drivers.interfaces import ArmStatus

log = logging.getLogger(__name__)

DEVICE = "crsplus"

# -- characters ----------------------------------------------------------------------
CR = b"\r"
CR_ECHO = b"\r\n"
LINE_END = b"\r\n"
PROMPT = b">>"
CTRL_C = b"\x03"
CTRL_U = b"\x15"
KILL_ANSWER = b"^U\r\n>>"  # the idle controller's answer to Ctrl-U
BELL = b"\x07"
MAX_LINE = 72

# -- the arm -----------------------------------------------------------------------------
JOINT_COUNT = 5
PULSES_PER_DEGREE = (364, 364, 364, 254, 227)  # not decimal: see doc 4.1
UPPER_ARM_MM = 254.0
FOREARM_MM = 254.0
WRIST_TO_TIP_MM = 160.0
GRIPPER_MAX_MM = 75.0
DECIMALS = 2
RESOLUTION_DEG = 10.0**-DECIMALS

# -- error codes ---------------------------------------------------------------------------
COMMAND_ERROR = 12
ARGUMENT_ERROR = 13
VALUE_OUT_OF_RANGE = 14
JOINT_LIMIT = 20
NOT_HOMED = 21
AXIS_LIMP = 22
MOTION_HALTED = 23
ALREADY_HOMED = 24
COLLISION_STOP = 25  # latched: motion refused until CLEAR (doc 5.1)
ERROR_TEXTS = {
    COMMAND_ERROR: "COMMAND ERROR",
    ARGUMENT_ERROR: "ARGUMENT ERROR",
    VALUE_OUT_OF_RANGE: "VALUE OUT OF RANGE",
    JOINT_LIMIT: "JOINT LIMIT",
    NOT_HOMED: "NOT HOMED",
    AXIS_LIMP: "AXIS LIMP",
    MOTION_HALTED: "MOTION HALTED",
    ALREADY_HOMED: "ALREADY HOMED",
    COLLISION_STOP: "COLLISION STOP",
}

# -- verbs ---------------------------------------------------------------------------------
NOHELP = "NOHELP"
HOME = "HOME"
READY = "READY"
OPEN = "OPEN"
CLOSE = "CLOSE"
HALT = "HALT"
CLEAR = "CLEAR"
W0 = "W0"
W2 = "W2"
STATUS = "STATUS"
SPEED_QUERY = "SPEED"
MOTION_VERBS = frozenset({"MA", "MI", "JOINT", "READY"})
MOTION_ARGUMENTS = {"MA": JOINT_COUNT, "MI": JOINT_COUNT, "JOINT": 2, "READY": 0}
GRIPPER_VERBS = frozenset({"OPEN", "CLOSE", "GRIP"})
CONTINUOUS_VERBS = frozenset({"W1", "W3", "W5"})
# Every verb of docs/protocols/crsplus.md. RAPL-II firmware knows more, and some of them
# move (MOVE, APPRO, DEPART, JOG...): a raw line with any other verb would pass the joint
# limits and the protective stop by, so the driver refuses it.
KNOWN_VERBS = MOTION_VERBS | GRIPPER_VERBS | CONTINUOUS_VERBS | frozenset(
    {NOHELP, "HELP", HOME, SPEED_QUERY, HALT, "LIMP", "NOLIMP", W0, W2, STATUS, CLEAR})

_ANGLE = r"-?[0-9]{1,6}\.[0-9]{2}"
_ERROR_LINE = re.compile(r"([0-9]{3})-([A-Z][A-Z ]*)\.")
_PULSES_ROW = re.compile(r"PULSES" + r" (-?[0-9]{1,9})" * JOINT_COUNT)
_JOINTS_ROW = re.compile(r"JOINTS" + f" ({_ANGLE})" * JOINT_COUNT)
_WORLD_ROW = re.compile(r"WORLD" + f" ({_ANGLE})" * 5)
_FLAGS = rf"([YN]{{{JOINT_COUNT}}})"
_STATUS_LINE = re.compile(
    r"ERROR ([0-9]{3}) SPEED ([0-9]{3}) HOMED ([YN]) DONE " + _FLAGS + " LIMP " + _FLAGS
)
_SPEED_LINE = re.compile(r"SPEED ([0-9]{3})")
_NUMBER = re.compile(r"[+-]?[0-9]+(?:\.[0-9]+)?")
_INTEGER = re.compile(r"[+-]?[0-9]+")


# ==========================================================================================
# Formatting
# ==========================================================================================
def format_number(value: float, what: str = "value") -> str:
    """``value`` to 0.01, without trailing zeros ("90", "0.5"); LimitViolation for non-finite or
    absurd values."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise LimitViolation(f"{DEVICE}: {what} {value!r} is not a number")
    number = float(value)
    if not math.isfinite(number) or abs(number) >= 1e6:
        raise LimitViolation(f"{DEVICE}: {what} {value!r} cannot be sent (not finite or too large)")
    text = f"{number:.{DECIMALS}f}".rstrip("0").rstrip(".")
    # The grammar allows "90" for 90.00 (section 3): each character typed is one more that a
    # noisy line can damage, and a damaged one costs retyping the whole line.
    return "0" if text == "-0" else text


def quantize(value: float) -> float:
    """The value the controller will receive for ``value`` (what ``format_number`` sends)."""
    return float(format_number(value))


def _line(text: str) -> str:
    if len(text) > MAX_LINE:
        raise LimitViolation(f"{DEVICE}: command {text[:20]!r}... longer than {MAX_LINE} characters")
    return text


def _angles(values: Sequence[float], what: str) -> str:
    values = list(values)
    if len(values) != JOINT_COUNT:
        raise LimitViolation(f"{DEVICE}: {what} needs {JOINT_COUNT} values, got {len(values)}")
    return ",".join(format_number(v, f"{what} joint {i + 1}") for i, v in enumerate(values))


def _joint_number(joint: int) -> int:
    if isinstance(joint, bool) or not isinstance(joint, int) or not 1 <= joint <= JOINT_COUNT:
        raise LimitViolation(f"{DEVICE}: joint number {joint!r} outside 1..{JOINT_COUNT}")
    return joint


def move_absolute(joints_deg: Sequence[float]) -> str:
    """``MA j1,...,j5``."""
    return _line("MA " + _angles(joints_deg, "MA"))


def move_incremental(deltas_deg: Sequence[float]) -> str:
    """``MI d1,...,d5``."""
    return _line("MI " + _angles(deltas_deg, "MI"))


def move_joint(joint: int, delta_deg: float) -> str:
    """``JOINT n,deg`` (relative move of one joint)."""
    return _line(f"JOINT {_joint_number(joint)},{format_number(delta_deg, 'JOINT increment')}")


def set_speed(percent: int) -> str:
    """``SPEED pct``."""
    if isinstance(percent, bool) or not isinstance(percent, int) or not 1 <= percent <= 100:
        raise LimitViolation(f"{DEVICE}: speed {percent!r} outside 1..100")
    return f"SPEED {percent}"


def grip(width_mm: float) -> str:
    """``GRIP mm``."""
    text = format_number(width_mm, "gripper width")
    if not 0.0 <= float(text) <= GRIPPER_MAX_MM:
        raise LimitViolation(f"{DEVICE}: gripper width {width_mm!r} outside 0..{GRIPPER_MAX_MM}")
    return f"GRIP {text}"


def limp(joint: int | None = None) -> str:
    """``LIMP`` (all joints) or ``LIMP n``."""
    return "LIMP" if joint is None else f"LIMP {_joint_number(joint)}"


def nolimp(joint: int | None = None) -> str:
    """``NOLIMP`` (all joints) or ``NOLIMP n``."""
    return "NOLIMP" if joint is None else f"NOLIMP {_joint_number(joint)}"


def check_command_text(text: str) -> str:
    """A free-form command line made safe to type: upper case, printable ASCII, short enough."""
    if not isinstance(text, str):
        raise LimitViolation(f"{DEVICE}: command must be text, got {type(text).__name__}")
    line = text.strip().upper()
    if not all(" " <= ch <= "~" for ch in line):
        raise LimitViolation(f"{DEVICE}: command {text!r} contains characters that are not printable ASCII")
    return _line(line)


def split_command(line: str) -> tuple[str, list[str]]:
    """(verb, arguments) of a command line, per the dialect's grammar (commas and/or spaces)."""
    verb, _, rest = line.strip().upper().partition(" ")
    return verb, [a for a in re.split(r"[,\s]+", rest.strip()) if a]


def parse_number_argument(token: str) -> float:
    """One numeric argument per the dialect's grammar; LimitViolation if it is not one."""
    if not _NUMBER.fullmatch(token):
        raise LimitViolation(f"{DEVICE}: argument {token!r} is not a number")
    return float(token)


def parse_integer_argument(token: str) -> int:
    if not _INTEGER.fullmatch(token):
        raise LimitViolation(f"{DEVICE}: argument {token!r} is not an integer")
    return int(token)


def motion_completion(prefix: str) -> int | None:
    """The fewest characters that, typed after ``prefix``, make a line the controller runs as a
    motion (MA, MI, JOINT, READY: section 4's grammar), or None if none can.

    A host that lost its line halfway through typing knows which prefix the controller holds
    (every echo before the failure matched); a damaged byte becoming a CR runs that prefix, and
    each further character it would need is another damaged byte that must land just so.
    """
    text = prefix.upper().lstrip()
    verb, space, rest = text.partition(" ")
    best: int | None = None
    for motion, count in MOTION_ARGUMENTS.items():
        arguments_min = 2 * count - 1 if count else 0  # "1,1,...": a digit each, separators between
        if not space:
            if not motion.startswith(verb):
                continue
            need = len(motion) - len(verb) + (1 + arguments_min if count else 0)
        elif verb != motion or (count == 0 and rest.strip()):
            continue
        elif count == 0:
            need = 0
        else:
            args = [a for a in re.split(r"[,\s]+", rest) if a]
            if len(args) > count or any(not _NUMBER.fullmatch(a) for a in args[:-1]):
                continue
            if not args or rest[-1] in ", ":
                need = 2 * (count - len(args)) - 1
            elif _NUMBER.fullmatch(args[-1]):
                need = 2 * (count - len(args))
            elif re.fullmatch(r"[+-]?([0-9]+\.)?", args[-1]):
                need = 1 + 2 * (count - len(args))
            else:
                continue
        best = need if best is None else min(best, need)
    return best


# ==========================================================================================
# Kinematics (nominal geometry, for the WORLD row)
# ==========================================================================================
@dataclass(frozen=True)
class WorldPose:
    """Gripper tip in the arm's base frame: mm, and pitch/roll in degrees."""

    x_mm: float
    y_mm: float
    z_mm: float
    pitch_deg: float
    roll_deg: float


@dataclass(frozen=True)
class PositionReport:
    """One W0 or W2 reply: encoder counts, joint angles and (unless damaged) the world pose."""

    pulses: tuple[int, ...]
    joints_deg: tuple[float, ...]
    world: WorldPose | None


def forward_kinematics(joints_deg: Sequence[float]) -> WorldPose:
    """Nominal forward kinematics (doc section 4.1)."""
    waist, shoulder, elbow, pitch, roll = (float(j) for j in joints_deg)
    a1 = math.radians(shoulder)
    a2 = math.radians(shoulder + elbow)
    a3 = math.radians(shoulder + elbow + pitch)
    reach = UPPER_ARM_MM * math.cos(a1) + FOREARM_MM * math.cos(a2) + WRIST_TO_TIP_MM * math.cos(a3)
    height = UPPER_ARM_MM * math.sin(a1) + FOREARM_MM * math.sin(a2) + WRIST_TO_TIP_MM * math.sin(a3)
    w = math.radians(waist)
    return WorldPose(reach * math.cos(w), reach * math.sin(w), height, shoulder + elbow + pitch, roll)


# ==========================================================================================
# Parsing
# ==========================================================================================
def _text(line: object, what: str) -> str:
    if not isinstance(line, str):
        raise ProtocolError(f"{DEVICE}: {what} must be text, got {type(line).__name__}")
    return line


def is_error_line(line: str) -> bool:
    return isinstance(line, str) and _ERROR_LINE.fullmatch(line) is not None


def parse_error_line(line: str) -> tuple[int, str]:
    """``NNN-TEXT.`` -> (code, text)."""
    match = _ERROR_LINE.fullmatch(_text(line, "error line"))
    if match is None:
        raise ProtocolError(f"{DEVICE}: not an error line: {line!r}")
    return int(match.group(1)), match.group(2)


def parse_pulses_row(line: str) -> tuple[int, ...]:
    match = _PULSES_ROW.fullmatch(_text(line, "PULSES row"))
    if match is None:
        raise ProtocolError(f"{DEVICE}: malformed PULSES row: {line!r}")
    return tuple(int(g) for g in match.groups())


def parse_joints_row(line: str) -> tuple[float, ...]:
    match = _JOINTS_ROW.fullmatch(_text(line, "JOINTS row"))
    if match is None:
        raise ProtocolError(f"{DEVICE}: malformed JOINTS row: {line!r}")
    return tuple(float(g) for g in match.groups())


def parse_world_row(line: str) -> WorldPose:
    match = _WORLD_ROW.fullmatch(_text(line, "WORLD row"))
    if match is None:
        raise ProtocolError(f"{DEVICE}: malformed WORLD row: {line!r}")
    return WorldPose(*(float(g) for g in match.groups()))


def pulses_agree(pulses: Sequence[int], joints_deg: Sequence[float]) -> bool:
    """True if the PULSES and JOINTS rows describe the same angles (doc 4.1 tolerance)."""
    return len(pulses) == len(joints_deg) == JOINT_COUNT and all(
        abs(j * ppd - p) <= 0.005 * ppd + 0.5 + 1e-6 for p, j, ppd in zip(pulses, joints_deg, PULSES_PER_DEGREE)
    )


def world_agrees(joints_deg: Sequence[float], world: WorldPose, tol_mm: float = 1.0, tol_deg: float = 0.1) -> bool:
    """True if the WORLD row is the forward kinematics of the JOINTS row (within rounding).

    Catches damage to the integer digits of the world row; its last decimals
    are informational and not checked any tighter.
    """
    expected = forward_kinematics(joints_deg)
    return (
        abs(expected.x_mm - world.x_mm) <= tol_mm
        and abs(expected.y_mm - world.y_mm) <= tol_mm
        and abs(expected.z_mm - world.z_mm) <= tol_mm
        and abs(expected.pitch_deg - world.pitch_deg) <= tol_deg
        and abs(expected.roll_deg - world.roll_deg) <= tol_deg
    )


def parse_position(lines: Sequence[str], require_world: bool = True) -> PositionReport:
    """The three rows of a W0/W2 reply, cross-checked.

    With ``require_world=False`` a missing or damaged WORLD row gives
    ``world=None`` instead of an error (the joints are what a host acts on).
    """
    if isinstance(lines, (str, bytes)) or not isinstance(lines, Sequence):
        raise ProtocolError(f"{DEVICE}: position reply must be a sequence of lines")
    if len(lines) < 2 or (require_world and len(lines) != 3) or len(lines) > 3:
        raise ProtocolError(f"{DEVICE}: position reply has {len(lines)} lines, expected 3")
    pulses = parse_pulses_row(lines[0])
    joints = parse_joints_row(lines[1])
    if not pulses_agree(pulses, joints):
        raise ProtocolError(f"{DEVICE}: PULSES row {lines[0]!r} disagrees with JOINTS row {lines[1]!r}")
    world: WorldPose | None = None
    try:
        if len(lines) < 3:
            raise ProtocolError(f"{DEVICE}: position reply has no WORLD row")
        world = parse_world_row(lines[2])
        if not world_agrees(joints, world):
            raise ProtocolError(f"{DEVICE}: WORLD row {lines[2]!r} disagrees with JOINTS row {lines[1]!r}")
    except ProtocolError:
        if require_world:
            raise
        world = None
    return PositionReport(pulses, joints, world)


def parse_status(line: str) -> ArmStatus:
    """``ERROR eee SPEED sss HOMED h DONE ddddd LIMP lllll`` -> ArmStatus."""
    match = _STATUS_LINE.fullmatch(_text(line, "STATUS line"))
    if match is None:
        raise ProtocolError(f"{DEVICE}: malformed STATUS line: {line!r}")
    error, speed, homed, done, limp_flags = match.groups()
    speed_pct = int(speed)
    if not 1 <= speed_pct <= 100:
        raise ProtocolError(f"{DEVICE}: STATUS speed {speed_pct} outside 1..100: {line!r}")
    return ArmStatus(
        last_error=int(error),
        speed_pct=speed_pct,
        homed=homed == "Y",
        done=tuple(f == "Y" for f in done),
        limp=tuple(f == "Y" for f in limp_flags),
    )


def parse_speed(line: str) -> int:
    """``SPEED sss`` -> percent."""
    match = _SPEED_LINE.fullmatch(_text(line, "SPEED line"))
    if match is None:
        raise ProtocolError(f"{DEVICE}: malformed SPEED line: {line!r}")
    percent = int(match.group(1))
    if not 1 <= percent <= 100:
        raise ProtocolError(f"{DEVICE}: speed {percent} outside 1..100: {line!r}")
    return percent


@dataclass(frozen=True)
class Reply:
    """The output of one command line: its lines (echo and prompt removed) and its error, if any."""

    lines: tuple[str, ...]
    error: tuple[int, str] | None


def _decode_line(raw: bytes) -> str:
    if any(b < 0x20 or b > 0x7E for b in raw):
        raise ProtocolError(f"{DEVICE}: reply line {raw!r} contains non-printable bytes")
    return raw.decode("ascii")


def parse_reply(data: bytes) -> Reply:
    """Frame what the controller sent after a command's CR: CR LF, lines ending CR LF, ``>>``.

    An error line must be the last line; any other shape raises ProtocolError.
    """
    if not isinstance(data, (bytes, bytearray)):
        raise ProtocolError(f"{DEVICE}: reply must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if not data.startswith(CR_ECHO):
        raise ProtocolError(f"{DEVICE}: reply does not start with the CR echo: {data[:16]!r}")
    if not data.endswith(PROMPT) or len(data) < len(CR_ECHO) + len(PROMPT):
        raise ProtocolError(f"{DEVICE}: reply does not end with the prompt: {data[-16:]!r}")
    body = data[len(CR_ECHO) : -len(PROMPT)]
    if body and not body.endswith(LINE_END):
        raise ProtocolError(f"{DEVICE}: reply's last line is not terminated: {body[-16:]!r}")
    lines = tuple(_decode_line(raw) for raw in body.split(LINE_END)[:-1]) if body else ()
    if any(PROMPT.decode() in line for line in lines):
        raise ProtocolError(f"{DEVICE}: prompt inside a reply line: {lines!r}")
    errors = [i for i, line in enumerate(lines) if is_error_line(line)]
    error = None
    if errors:
        if errors != [len(lines) - 1]:
            raise ProtocolError(f"{DEVICE}: error line not last in reply: {lines!r}")
        error = parse_error_line(lines[-1])
    return Reply(lines, error)


def complete_lines(data: object) -> list[str]:
    """Lenient framing for reads: the lines of ``data`` that are both preceded and ended by a
    line end (a CR, an LF or both: on a noisy line one of the pair is often damaged).

    Used when a reply may be damaged: every segment between two line ends is
    returned, decoded as Latin-1 and possibly damaged (the row and field
    parsers validate it); never raises.
    """
    if not isinstance(data, (bytes, bytearray)):
        return []
    data = bytes(data)
    end = data.rfind(PROMPT)
    if end >= 0:
        data = data[:end]
    return [raw.decode("latin-1") for raw in re.split(rb"[\r\n]+", data)[1:-1] if raw]


# -- field by field, for damaged replies ---------------------------------------------------
# These never raise: a line whose label or separators are damaged gives None, a
# damaged field gives None in its place. A host confirms each surviving field
# on its own (against another row, a second reading or what it expects).
_PULSES_FIELD = re.compile(r"-?[0-9]{1,9}")
_ANGLE_FIELD = re.compile(_ANGLE)
_CODE_FIELD = re.compile(r"[0-9]{3}")
_FLAGS_FIELD = re.compile(rf"[YN]{{{JOINT_COUNT}}}")


def _edits(a: str, b: str) -> int:
    """Levenshtein distance: characters inserted, deleted or replaced to make ``a`` into ``b``."""
    row = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        diagonal, row[0] = row[0], i
        for j, cb in enumerate(b, 1):
            diagonal, row[j] = row[j], min(row[j] + 1, row[j - 1] + 1, diagonal + (ca != cb))
    return row[-1]


def label_matches(word: str, label: str) -> bool:
    """Is ``word`` the fixed label ``label`` of a row or field, damaged in at most a third of
    its characters? A row is told by its place and shape (a label, then ``count`` fields);
    the label only has to be recognisable, since what a host acts on is the fields, each
    cross-checked (PULSES against JOINTS, or read twice)."""
    return _edits(word, label) <= max(1, len(label) // 3)


def _row_parts(line: object, label: str, count: int) -> list[str] | None:
    if not isinstance(line, str):
        return None
    parts = line.split(" ")
    if len(parts) != count + 1 or not label_matches(parts[0], label):
        return None
    return parts[1:]


def pulses_fields(line: str) -> list[int | None] | None:
    """The five counts of a PULSES row (None for a damaged one), or None if it is not one."""
    parts = _row_parts(line, "PULSES", JOINT_COUNT)
    if parts is None:
        return None
    return [int(p) if _PULSES_FIELD.fullmatch(p) else None for p in parts]


def joints_fields(line: str) -> list[float | None] | None:
    """The five angles of a JOINTS row (None for a damaged one), or None if it is not one."""
    parts = _row_parts(line, "JOINTS", JOINT_COUNT)
    if parts is None:
        return None
    return [float(p) if _ANGLE_FIELD.fullmatch(p) else None for p in parts]


def pulse_agrees(joint: int, pulses: int, degrees: float) -> bool:
    """Does one PULSES field (joint index 0..4) describe the same angle as one JOINTS field?"""
    ppd = PULSES_PER_DEGREE[joint]
    return abs(degrees * ppd - pulses) <= 0.005 * ppd + 0.5 + 1e-6


@dataclass(frozen=True)
class StatusFields:
    """The fields of a STATUS line that survived (None for a damaged one)."""

    last_error: int | None
    speed_pct: int | None
    homed: bool | None
    done: tuple[bool, ...] | None
    limp: tuple[bool, ...] | None

    def complete(self) -> ArmStatus | None:
        if (self.last_error is None or self.speed_pct is None or self.homed is None or self.done is None
                or self.limp is None):
            return None
        return ArmStatus(self.last_error, self.speed_pct, self.homed, self.done, self.limp)


def status_fields(line: str) -> StatusFields | None:
    """The fields of a possibly damaged STATUS line, or None if its layout did not survive."""
    parts = _row_parts(line, "ERROR", 9)
    if parts is None:
        return None
    error, speed_label, speed, homed_label, homed, done_label, done, limp_label, limp_flags = parts
    speed_pct = int(speed) if label_matches(speed_label, "SPEED") and _CODE_FIELD.fullmatch(speed) else None
    return StatusFields(
        last_error=int(error) if _CODE_FIELD.fullmatch(error) else None,
        speed_pct=speed_pct if speed_pct is not None and 1 <= speed_pct <= 100 else None,
        homed=(homed == "Y") if label_matches(homed_label, "HOMED") and homed in ("Y", "N") else None,
        done=tuple(f == "Y" for f in done)
        if label_matches(done_label, "DONE") and _FLAGS_FIELD.fullmatch(done) else None,
        limp=tuple(f == "Y" for f in limp_flags)
        if label_matches(limp_label, "LIMP") and _FLAGS_FIELD.fullmatch(limp_flags)
        else None,
    )


__all__ = [
    "CR",
    "CR_ECHO",
    "CTRL_C",
    "CTRL_U",
    "DEVICE",
    "ERROR_TEXTS",
    "JOINT_COUNT",
    "KILL_ANSWER",
    "PROMPT",
    "PULSES_PER_DEGREE",
    "PositionReport",
    "Reply",
    "StatusFields",
    "WorldPose",
    "check_command_text",
    "complete_lines",
    "format_number",
    "forward_kinematics",
    "grip",
    "is_error_line",
    "joints_fields",
    "label_matches",
    "limp",
    "motion_completion",
    "move_absolute",
    "move_incremental",
    "move_joint",
    "nolimp",
    "parse_error_line",
    "parse_joints_row",
    "parse_position",
    "parse_pulses_row",
    "parse_reply",
    "parse_speed",
    "parse_status",
    "parse_world_row",
    "pulse_agrees",
    "pulses_agree",
    "pulses_fields",
    "quantize",
    "set_speed",
    "split_command",
    "status_fields",
    "world_agrees",
]
