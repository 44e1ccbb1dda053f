"""Unit tests of the RAPL-II codec (drivers/crsplus/rapl.py): formatting, parsing, fuzzing.

The expected texts are written out from docs/protocols/crsplus.md by hand, so
the codec is checked against the document, not against itself.
"""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import LimitViolation, ProtocolError
from drivers.crsplus import rapl
from drivers.interfaces import ArmStatus

READY_W0 = [
    "PULSES 0 32760 0 0 0",
    "JOINTS 0.00 90.00 0.00 0.00 0.00",
    "WORLD 0.00 0.00 668.00 90.00 0.00",
]


# ---------------------------------------------------------------------------------------------
# Formatting
# ---------------------------------------------------------------------------------------------
def test_motion_commands_give_hundredths_without_trailing_zeros() -> None:
    assert rapl.move_absolute([0, 90, -12.345, 1e-9, -0.004]) == "MA 0,90,-12.35,0,0"
    assert rapl.move_absolute([100, 10.5, -0.1, 250.01, 0.0999]) == "MA 100,10.5,-0.1,250.01,0.1"
    assert rapl.move_incremental([0.5, -0.25, 0, 0, 1]) == "MI 0.5,-0.25,0,0,1"
    assert rapl.move_joint(1, 0.5) == "JOINT 1,0.5"
    assert rapl.move_joint(5, -180) == "JOINT 5,-180"


def test_simple_commands() -> None:
    assert (rapl.NOHELP, rapl.HOME, rapl.READY, rapl.OPEN, rapl.CLOSE, rapl.HALT) == (
        "NOHELP", "HOME", "READY", "OPEN", "CLOSE", "HALT",
    )
    assert (rapl.W0, rapl.W2, rapl.STATUS, rapl.SPEED_QUERY) == ("W0", "W2", "STATUS", "SPEED")
    assert rapl.set_speed(50) == "SPEED 50"
    assert rapl.set_speed(1) == "SPEED 1" and rapl.set_speed(100) == "SPEED 100"
    assert rapl.grip(30) == "GRIP 30"
    assert rapl.grip(0) == "GRIP 0" and rapl.grip(75) == "GRIP 75"
    assert rapl.limp() == "LIMP" and rapl.limp(3) == "LIMP 3"
    assert rapl.nolimp() == "NOLIMP" and rapl.nolimp(5) == "NOLIMP 5"


def test_control_characters_and_prompt() -> None:
    assert rapl.CR == b"\r" and rapl.CR_ECHO == b"\r\n" and rapl.PROMPT == b">>"
    assert rapl.CTRL_C == b"\x03" and rapl.CTRL_U == b"\x15"
    assert rapl.KILL_ANSWER == b"^U\r\n>>"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e6, -1e7, True, "1", None])
def test_non_finite_or_non_numbers_are_refused(bad: object) -> None:
    with pytest.raises(LimitViolation):
        rapl.move_absolute([0, 0, bad, 0, 0])  # type: ignore[list-item]
    with pytest.raises(LimitViolation):
        rapl.move_joint(2, bad)  # type: ignore[arg-type]
    with pytest.raises(LimitViolation):
        rapl.grip(bad)  # type: ignore[arg-type]


def test_out_of_range_arguments_are_refused() -> None:
    for call in (
        lambda: rapl.move_absolute([0, 0, 0, 0]),
        lambda: rapl.move_incremental([0] * 6),
        lambda: rapl.move_joint(0, 1),
        lambda: rapl.move_joint(6, 1),
        lambda: rapl.move_joint(True, 1),  # type: ignore[arg-type]
        lambda: rapl.set_speed(0),
        lambda: rapl.set_speed(101),
        lambda: rapl.set_speed(50.0),  # type: ignore[arg-type]
        lambda: rapl.grip(-0.01),
        lambda: rapl.grip(75.01),
        lambda: rapl.limp(0),
        lambda: rapl.nolimp(6),
    ):
        with pytest.raises(LimitViolation):
            call()


def test_quantize_is_what_goes_on_the_wire() -> None:
    assert rapl.quantize(0.125) == float(rapl.format_number(0.125))
    assert rapl.quantize(-0.001) == 0.0
    assert rapl.format_number(-0.001) == "0"


def test_free_text_commands_are_checked() -> None:
    assert rapl.check_command_text("  w0 ") == "W0"
    with pytest.raises(LimitViolation):
        rapl.check_command_text("W0\rMA 1,2,3,4,5")
    with pytest.raises(LimitViolation):
        rapl.check_command_text("X" * 73)
    with pytest.raises(LimitViolation):
        rapl.check_command_text("SPEED 5\x03")
    assert rapl.split_command("ma 1, 2,3 4,5") == ("MA", ["1", "2", "3", "4", "5"])
    assert rapl.split_command("HOME") == ("HOME", [])


# ---------------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------------
def test_error_lines() -> None:
    assert rapl.parse_error_line("012-COMMAND ERROR.") == (12, "COMMAND ERROR")
    assert rapl.parse_error_line("023-MOTION HALTED.") == (23, "MOTION HALTED")
    assert rapl.is_error_line("020-JOINT LIMIT.")
    for bad in ("012-COMMAND ERROR", "12-COMMAND ERROR.", "012 COMMAND ERROR.", "JOINTS 0.00", "", "012-.",
                "012-command error."):
        assert not rapl.is_error_line(bad)
        with pytest.raises(ProtocolError):
            rapl.parse_error_line(bad)


def test_error_codes_table() -> None:
    assert rapl.ERROR_TEXTS[rapl.COMMAND_ERROR] == "COMMAND ERROR" and rapl.COMMAND_ERROR == 12
    assert {rapl.ARGUMENT_ERROR, rapl.VALUE_OUT_OF_RANGE, rapl.JOINT_LIMIT, rapl.NOT_HOMED} == {13, 14, 20, 21}
    assert {rapl.AXIS_LIMP, rapl.MOTION_HALTED, rapl.ALREADY_HOMED} == {22, 23, 24}


def test_position_rows_of_the_ready_pose() -> None:
    report = rapl.parse_position(READY_W0)
    assert report.pulses == (0, 32760, 0, 0, 0)
    assert report.joints_deg == (0.0, 90.0, 0.0, 0.0, 0.0)
    assert report.world == rapl.WorldPose(0.0, 0.0, 668.0, 90.0, 0.0)


def test_position_rows_cross_checks() -> None:
    # A damaged digit in JOINTS no longer matches PULSES, down to the last one.
    with pytest.raises(ProtocolError, match="disagrees"):
        rapl.parse_position(["PULSES 0 32760 0 0 0", "JOINTS 0.00 80.00 0.00 0.00 0.00", READY_W0[2]])
    with pytest.raises(ProtocolError, match="disagrees"):
        rapl.parse_position(["PULSES 0 32760 0 0 0", "JOINTS 0.00 90.01 0.00 0.00 0.00", READY_W0[2]])
    # A digit lost from both rows does not leave them agreeing (12198 = 33.51 deg at 364/deg).
    with pytest.raises(ProtocolError, match="disagrees"):
        rapl.parse_position(["PULSES 0 2198 0 0 0", "JOINTS 0.00 3.51 0.00 0.00 0.00"], require_world=False)
    with pytest.raises(ProtocolError, match="WORLD"):
        rapl.parse_position(READY_W0[:2] + ["WORLD 0.00 0.00 628.00 90.00 0.00"])
    partial = rapl.parse_position(READY_W0[:2] + ["WORLD 0.00 0.00 6\xe78.00 90.00 0.00"], require_world=False)
    assert partial.joints_deg[1] == 90.0 and partial.world is None
    with pytest.raises(ProtocolError):
        rapl.parse_position(READY_W0[:2])
    with pytest.raises(ProtocolError):
        rapl.parse_position(["JOINTS 0.00 90.00 0.00 0.00 0.00", READY_W0[0], READY_W0[2]])
    with pytest.raises(ProtocolError):
        rapl.parse_position(["PULSES 0 32760 0 0", READY_W0[1], READY_W0[2]])
    with pytest.raises(ProtocolError):
        rapl.parse_position(["PULSES 0 32760 0 0 0", "JOINTS 0.00 90.0 0.00 0.00 0.00", READY_W0[2]])


def test_pulses_per_degree_per_joint() -> None:
    assert rapl.PULSES_PER_DEGREE == (364, 364, 364, 254, 227)
    rows = ["PULSES 3640 -7280 182 -381 45", "JOINTS 10.00 -20.00 0.50 -1.50 0.20"]
    assert rapl.parse_position(rows, require_world=False).pulses == (3640, -7280, 182, -381, 45)
    # For a commanded position given to 0.01 deg, 0.01 deg more or less in JOINTS never agrees.
    for joint, ppd in enumerate(rapl.PULSES_PER_DEGREE):
        count = round(12.34 * ppd)
        assert rapl.pulse_agrees(joint, count, 12.34)
        assert not rapl.pulse_agrees(joint, count, 12.35) and not rapl.pulse_agrees(joint, count, 12.33)


def test_forward_kinematics_follows_the_stated_conventions() -> None:
    up = rapl.forward_kinematics([0, 90, 0, 0, 0])
    assert (up.x_mm, up.y_mm, up.pitch_deg) == pytest.approx((0.0, 0.0, 90.0), abs=1e-9)
    assert up.z_mm == pytest.approx(668.0)
    flat = rapl.forward_kinematics([0, 0, 0, 0, 0])  # stretched out along +X at shoulder height
    assert (flat.x_mm, flat.y_mm, flat.z_mm) == pytest.approx((668.0, 0.0, 0.0), abs=1e-9)
    left = rapl.forward_kinematics([90, 0, 0, 0, 15])  # waist positive is counter-clockwise: +Y
    assert (left.x_mm, left.y_mm, left.roll_deg) == pytest.approx((0.0, 668.0, 15.0), abs=1e-9)
    bent = rapl.forward_kinematics([0, 90, -90, 0, 0])  # upper arm up, forearm and gripper forward
    assert (bent.x_mm, bent.z_mm, bent.pitch_deg) == pytest.approx((414.0, 254.0, 0.0), abs=1e-9)
    wrist = rapl.forward_kinematics([0, 90, -90, -90, 0])  # gripper pointing down
    assert (wrist.x_mm, wrist.z_mm, wrist.pitch_deg) == pytest.approx((254.0, 94.0, -90.0), abs=1e-9)


def test_status_line() -> None:
    status = rapl.parse_status("ERROR 000 SPEED 050 HOMED Y DONE YYYYY LIMP NNYNN")
    assert status == ArmStatus(0, 50, True, (True,) * 5, (False, False, True, False, False))
    assert rapl.parse_status("ERROR 021 SPEED 100 HOMED N DONE NNNNN LIMP YYYYY").last_error == 21
    for bad in (
        "ERROR 000 SPEED 50 HOMED Y DONE YYYYY LIMP NNNNN",
        "ERROR 000 SPEED 000 HOMED Y DONE YYYYY LIMP NNNNN",
        "ERROR 000 SPEED 050 HOMED Y DONE YYYY LIMP NNNNN",
        "ERROR 000 SPEED 050 HOMED X DONE YYYYY LIMP NNNNN",
        "ERROR 000 SPEED 050 HOMED Y DONE YYYYY LIMP NNNNN ",
    ):
        with pytest.raises(ProtocolError):
            rapl.parse_status(bad)


def test_speed_report() -> None:
    assert rapl.parse_speed("SPEED 050") == 50
    assert rapl.parse_speed("SPEED 100") == 100
    for bad in ("SPEED 50", "SPEED 000", "SPEED 101", "SPEED  50", "speed 050"):
        with pytest.raises(ProtocolError):
            rapl.parse_speed(bad)


def test_reply_framing() -> None:
    assert rapl.parse_reply(b"\r\n>>") == rapl.Reply((), None)
    reply = rapl.parse_reply(b"\r\n" + "\r\n".join(READY_W0).encode() + b"\r\n>>")
    assert reply.lines == tuple(READY_W0) and reply.error is None
    assert rapl.parse_reply(b"\r\n012-COMMAND ERROR.\r\n>>").error == (12, "COMMAND ERROR")
    for bad in (
        b">>",
        b"\r\n",
        b"\n>>",
        b"\r\nSPEED 050>>",
        b"\r\nSPEED 050\r\n> >",
        b"\r\n012-COMMAND ERROR.\r\nSPEED 050\r\n>>",
        b"\r\nSPE\x83D 050\r\n>>",
        b"\r\n>>\r\n>>",
    ):
        with pytest.raises(ProtocolError):
            rapl.parse_reply(bad)


def test_lenient_framing_keeps_what_survived() -> None:
    damaged = b"\r\nPULSES 0 32760 0 0 0\r\nJOINTS 0.00 9\xb70.00 0.00 0.00 0.00\r\nWORLD 0.00\r>>"
    lines = rapl.complete_lines(damaged)
    assert lines[0] == "PULSES 0 32760 0 0 0" and lines[1].startswith("JOINTS")
    assert rapl.complete_lines(b"x PULSES 1 2 3 4 5\r\n") == []  # no line end before it
    # A CR or an LF alone ends a line: on a noisy line one of the pair is often damaged.
    assert rapl.complete_lines(b"x\nPULSES 1 2 3 4 5\r\x8bJOINTS 1 2\n>>") == ["PULSES 1 2 3 4 5", "\x8bJOINTS 1 2"]
    assert rapl.pulses_fields(lines[0]) == [0, 32760, 0, 0, 0]
    assert rapl.joints_fields(lines[1]) == [0.0, None, 0.0, 0.0, 0.0]
    assert rapl.joints_fields("JOINTS 0.00 90.00 0.00 0.00") is None
    # A row is told by its place and shape; its label only has to be recognisable.
    assert rapl.pulses_fields("PULSEZ 0 1 2 3 4") == [0, 1, 2, 3, 4]
    assert rapl.pulses_fields("P\x1bLSES 0 1 2 3 4") == [0, 1, 2, 3, 4]
    assert rapl.joints_fields("JOITS 0.00 90.00 0.00 0.00 0.00") == [0.0, 90.0, 0.0, 0.0, 0.0]
    assert rapl.pulses_fields("PUXXXZ 0 1 2 3 4") is None
    assert rapl.joints_fields("PULSES 0.00 90.00 0.00 0.00 0.00") is None  # the other row's label
    assert rapl.pulses_fields("JOINTS 0 1 2 3 4") is None
    assert rapl.pulse_agrees(1, 32760, 90.0)
    assert rapl.pulse_agrees(1, 32762, 90.0)  # a W2 rounding
    assert not rapl.pulse_agrees(1, 32760, 90.01)
    fields = rapl.status_fields("ERROR 0\xff0 SPEED 050 HOMED Y DONE YYYYY LIMP NNNNN")
    assert fields is not None and fields.last_error is None and fields.speed_pct == 50
    assert fields.complete() is None
    assert rapl.status_fields("ERROR 000 SPEED 050 HOMED Y DONE YYYYY LIMP  NNNNN") is None
    fields = rapl.status_fields("ERROR 000 SPE\x8bD 050 HOMED Y DONE YYYYY LIXP NNNNN")
    clean = rapl.parse_status("ERROR 000 SPEED 050 HOMED Y DONE YYYYY LIMP NNNNN")
    assert fields is not None and fields.complete() == clean
    fields = rapl.status_fields("ERROR 000 SPEED 050 HOMED Y DXXE YYYYY LIMP NNNNN")
    assert fields is not None and fields.done is None and fields.limp == (False,) * 5


def test_a_label_may_lose_a_third_of_its_characters() -> None:
    assert rapl.label_matches("JOINTS", "JOINTS") and rapl.label_matches("JOINTn", "JOINTS")
    assert rapl.label_matches("JOIS", "JOINTS") and not rapl.label_matches("JOI", "JOINTS")
    assert rapl.label_matches("DONE", "DONE") and rapl.label_matches("DOE", "DONE")
    assert not rapl.label_matches("DO", "DONE") and not rapl.label_matches("LIMP", "DONE")


def test_motion_completion_counts_the_characters_a_piece_of_a_motion_lacks() -> None:
    line = "MA 0.63,40.39,-23.57,-106.82,0.63"
    assert [rapl.motion_completion(line[:n]) for n in (len(line), len(line) - 1, len(line) - 2)] == [0, 0, 1]
    assert rapl.motion_completion("MA 0.63,40.39,-23.57,-106.82,") == 1
    assert rapl.motion_completion("MA 0.63,40.39,-23.57,-106.82") == 2
    assert rapl.motion_completion("MA 0.63,40.39,-23.5") == 4
    assert rapl.motion_completion("MA ") == 9 and rapl.motion_completion("M") == 11
    assert rapl.motion_completion("") == 5  # READY
    assert rapl.motion_completion("READ") == 1 and rapl.motion_completion("READY") == 0
    assert rapl.motion_completion("JOINT 2,") == 1 and rapl.motion_completion("JOINT 2,-") == 1
    assert rapl.motion_completion("JOINT 2") == 2 and rapl.motion_completion("JOINT 2,1") == 0
    assert rapl.motion_completion("W") is None and rapl.motion_completion("GRIP 3") is None
    assert rapl.motion_completion("MA 1,2,3,4,5,6") is None  # too many to be one


# ---------------------------------------------------------------------------------------------
# Fuzzing: damaged or arbitrary replies raise ProtocolError and nothing else
# ---------------------------------------------------------------------------------------------
TEXT_PARSERS = [
    rapl.parse_error_line,
    rapl.parse_pulses_row,
    rapl.parse_joints_row,
    rapl.parse_world_row,
    rapl.parse_status,
    rapl.parse_speed,
]

VALID_LINES = READY_W0 + [
    "ERROR 000 SPEED 050 HOMED Y DONE YYYYY LIMP NNNNN",
    "SPEED 050",
    "012-COMMAND ERROR.",
]


def _call_only_protocol_error(parser, value) -> None:  # type: ignore[no-untyped-def]
    try:
        parser(value)
    except ProtocolError:
        pass


@settings(max_examples=1500, deadline=None)
@given(st.one_of(st.text(max_size=80), st.sampled_from(VALID_LINES)), st.sampled_from(TEXT_PARSERS))
def test_fuzz_text_parsers(text: str, parser) -> None:  # type: ignore[no-untyped-def]
    _call_only_protocol_error(parser, text)


@st.composite
def _mutated_line(draw: st.DrawFn) -> str:
    line = list(draw(st.sampled_from(VALID_LINES)))
    for _ in range(draw(st.integers(1, 3))):
        position = draw(st.integers(0, len(line) - 1))
        action = draw(st.sampled_from(["replace", "drop", "insert"]))
        char = draw(st.characters(max_codepoint=255))
        if action == "replace":
            line[position] = char
        elif action == "drop" and len(line) > 1:
            del line[position]
        else:
            line.insert(position, char)
    return "".join(line)


@settings(max_examples=1500, deadline=None)
@given(_mutated_line(), st.sampled_from(TEXT_PARSERS))
def test_fuzz_text_parsers_with_damaged_valid_lines(text: str, parser) -> None:  # type: ignore[no-untyped-def]
    _call_only_protocol_error(parser, text)


@settings(max_examples=1000, deadline=None)
@given(
    st.lists(st.one_of(st.text(max_size=60), st.sampled_from(VALID_LINES), _mutated_line()), max_size=4),
    st.booleans(),
)
def test_fuzz_position_parser(lines: list[str], require_world: bool) -> None:
    try:
        report = rapl.parse_position(lines, require_world=require_world)
    except ProtocolError:
        return
    assert len(report.joints_deg) == rapl.JOINT_COUNT
    assert rapl.pulses_agree(report.pulses, report.joints_deg)


@settings(max_examples=1000, deadline=None)
@given(st.one_of(st.text(max_size=80), _mutated_line(), st.integers(), st.none()))
def test_fuzz_lenient_field_parsers_never_raise(line: object) -> None:
    rapl.pulses_fields(line)  # type: ignore[arg-type]
    rapl.joints_fields(line)  # type: ignore[arg-type]
    rapl.status_fields(line)  # type: ignore[arg-type]


def _reply_bytes(lines: list[str]) -> bytes:
    return b"\r\n" + b"".join(line.encode("latin-1") + b"\r\n" for line in lines) + b">>"


@st.composite
def _damaged_reply(draw: st.DrawFn) -> bytes:
    data = bytearray(_reply_bytes(draw(st.lists(st.sampled_from(VALID_LINES), max_size=3))))
    for _ in range(draw(st.integers(0, 3))):
        position = draw(st.integers(0, len(data) - 1))
        if draw(st.booleans()):
            data[position] ^= draw(st.integers(1, 255))
        else:
            del data[position]
        if not data:
            break
    return bytes(data)


@settings(max_examples=1500, deadline=None)
@given(st.one_of(st.binary(max_size=200), _damaged_reply()))
def test_fuzz_reply_framing(data: bytes) -> None:
    try:
        reply = rapl.parse_reply(data)
    except ProtocolError:
        pass
    else:
        assert all(rapl.PROMPT.decode() not in line for line in reply.lines)
    for line in rapl.complete_lines(data):  # lenient framing never raises
        assert isinstance(line, str)


@settings(max_examples=500, deadline=None)
@given(st.floats(min_value=-999_999, max_value=999_999, allow_nan=False))
def test_fuzz_number_formatting_round_trips(value: float) -> None:
    text = rapl.format_number(value)
    assert abs(float(text) - value) <= 0.005 + 1e-9
    assert re.fullmatch(r"-?[0-9]+(\.[0-9]?[1-9])?", text), text  # the grammar's numbers, no trailing zero
    assert float(text) == float(f"{value:.2f}") and text != "-0"
