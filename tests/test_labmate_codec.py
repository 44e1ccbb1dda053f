"""Unit tests of the Labmate wire codec (``drivers.labmate.codec``), no I/O.

Covers: the CRC check value; the worked frames of ``docs/protocols/labmate.md``;
round trips of every request and reply; refusal of values that do not fit
their fields; resynchronisation after garbage and after single-byte damage;
frames split at every byte boundary; and fuzzing (hypothesis) showing that no
input bytes make the decoder or any payload decoder raise anything but
``drivers.ProtocolError``. The rig's independent receiver
(``simrig.labmate_emu``) is checked against the same vectors.
"""

from __future__ import annotations

import binascii
import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import LimitViolation, ProtocolError
from drivers.labmate import codec
from simrig import labmate_emu

# Worked examples of docs/protocols/labmate.md, section "Worked frames".
DOC_FRAMES = [
    (1, codec.Hello(), "fa fb 02 01 01 ec 81 fe"),
    (2, codec.SetGeometry.from_units(20.0, 340.0), "fa fb 0a 02 02 40 0d 03 00 48 0d 00 00 eb b5 fe"),
    (3, codec.SetWatchdog.from_seconds(0.5), "fa fb 04 03 03 f4 01 a2 95 fe"),
    (4, codec.Move.from_units(1000.0, 200.0), "fa fb 08 04 10 10 27 00 00 c8 00 82 e3 fe"),
    (5, codec.Turn.from_units(-90.0, 45.0), "fa fb 08 05 11 d8 dc ff ff 94 11 e9 b1 fe"),
    (6, codec.SetVelocity.from_units(100.0, -10.0), "fa fb 06 06 12 64 00 18 fc b9 aa fe"),
    (7, codec.GetStatus(), "fa fb 02 07 21 28 0f fe"),
    (8, codec.GetOdometry(), "fa fb 02 08 20 37 0f fe"),
    (9, codec.Stop(), "fa fb 02 09 13 36 3a fe"),
    (10, codec.ClearFaults(), "fa fb 02 0a 14 82 1f fe"),
]
DOC_REPLIES = [
    (1, codec.Command.HELLO, codec.HelloReply(1, 0x0100, 600, 12000), "fa fb 09 01 81 01 00 01 58 02 e0 2e f0 cc fe"),
    (4, codec.Command.MOVE, codec.MotionReply(5000), "fa fb 06 04 90 88 13 00 00 08 32 fe"),
    (
        7,
        codec.Command.GET_STATUS,
        codec.StatusReply(0x05, 0x0000, 25200, 20000, 20000),
        "fa fb 0f 07 a1 05 00 00 70 62 20 4e 00 00 20 4e 00 00 b4 de fe",
    ),
    (
        8,
        codec.Command.GET_ODOMETRY,
        codec.OdometryReply(10000, -2500, 15708, 61234),
        "fa fb 12 08 a0 10 27 00 00 3c f6 ff ff 5c 3d 00 00 32 ef 00 00 63 9d fe",
    ),
    (9, codec.Command.STOP, codec.Ack(), "fa fb 02 09 93 be ab fe"),
    (4, codec.Command.MOVE, codec.Nak(codec.Command.MOVE, codec.ErrorCode.OUT_OF_RANGE, 2),
     "fa fb 05 04 ff 10 03 02 c6 b9 fe"),
]

ALL_MESSAGES = [
    codec.Hello, codec.SetGeometry, codec.SetWatchdog, codec.Move, codec.Turn, codec.SetVelocity, codec.Stop,
    codec.ClearFaults, codec.GetOdometry, codec.GetStatus, codec.Ack, codec.HelloReply, codec.MotionReply,
    codec.OdometryReply, codec.StatusReply, codec.Nak,
]
RANGES = {"B": (0, 0xFF), "H": (0, 0xFFFF), "h": (-0x8000, 0x7FFF), "I": (0, 0xFFFFFFFF),
          "i": (-0x80000000, 0x7FFFFFFF)}


def messages_of(cls: type[codec.Message]) -> st.SearchStrategy[codec.Message]:
    fields = [st.integers(*RANGES[code]) for _, code in cls.LAYOUT]
    return st.tuples(*fields).map(lambda values: cls(*values))


def any_request() -> st.SearchStrategy[codec.Message]:
    return st.one_of([messages_of(cls) for cls in codec.REQUEST_TYPES.values()])


def decode_all(chunks: list[bytes]) -> list[codec.Frame]:
    decoder = codec.FrameDecoder()
    frames = []
    for chunk in chunks:
        frames.extend(decoder.feed(chunk))
    return frames


# -- CRC and worked frames ----------------------------------------------------------


def test_crc_is_ccitt_false_with_its_check_value() -> None:
    assert codec.crc16(b"123456789") == codec.CRC_CHECK == 0x29B1
    assert codec.crc16(b"") == 0xFFFF
    for sample in (b"\x00", b"\xfa\xfb\x02", bytes(range(256))):
        assert codec.crc16(sample) == binascii.crc_hqx(sample, 0xFFFF)


@pytest.mark.parametrize("seq, message, wire", DOC_FRAMES)
def test_requests_encode_to_the_documented_bytes(seq: int, message: codec.Message, wire: str) -> None:
    assert codec.encode_request(seq, message).hex(" ") == wire
    [frame] = decode_all([bytes.fromhex(wire)])
    assert codec.decode_request(frame) == message


@pytest.mark.parametrize("seq, command, reply, wire", DOC_REPLIES)
def test_replies_encode_to_the_documented_bytes(seq: int, command: int, reply: codec.Message, wire: str) -> None:
    assert codec.encode_reply(seq, command, reply).hex(" ") == wire
    [frame] = decode_all([bytes.fromhex(wire)])
    assert frame.seq == seq
    assert codec.decode_reply(command, frame) == reply


@pytest.mark.parametrize("seq, message, wire", DOC_FRAMES)
def test_rig_formatter_and_receiver_agree_with_the_document(seq: int, message: codec.Message, wire: str) -> None:
    raw = bytes.fromhex(wire)
    assert labmate_emu.build_frame(seq, message.COMMAND, message.encode()) == raw
    receiver = labmate_emu.FrameReceiver()
    received = [f for i, byte in enumerate(b"\x00\xfa" + raw) for f in receiver.push(byte, i * 0.001)]
    assert [(f.seq, f.command, f.data) for f in received] == [(seq, message.COMMAND, message.encode())]


# -- round trips ------------------------------------------------------------------------


@settings(max_examples=500, deadline=None)
@given(seq=st.integers(0, 255), request=any_request())
def test_every_request_round_trips(seq: int, request: codec.Message) -> None:
    [frame] = decode_all([codec.encode_request(seq, request)])
    assert frame.seq == seq and frame.command == request.COMMAND
    assert codec.decode_request(frame) == request


@settings(max_examples=500, deadline=None)
@given(seq=st.integers(0, 255), command=st.sampled_from(list(codec.Command)), data=st.data())
def test_every_reply_round_trips(seq: int, command: codec.Command, data: st.DataObject) -> None:
    reply = data.draw(st.one_of(messages_of(codec.REPLY_TYPES[command]), messages_of(codec.Nak)))
    wire = codec.encode_reply(seq, command, reply)
    assert len(wire) <= codec.reply_frame_size(command)
    [frame] = decode_all([wire])
    assert frame.seq == seq and frame.is_reply
    assert codec.decode_reply(command, frame) == reply


def test_units_convert_both_ways() -> None:
    move = codec.Move.from_units(-123.46, 250.4)
    assert (move.distance_tenth_mm, move.speed_mm_s, move.distance_mm) == (-1235, 250, -123.5)
    turn = codec.Turn.from_units(90.0, 45.0)
    assert (turn.angle_centideg, turn.rate_centideg_s, turn.angle_deg, turn.rate_deg_s) == (9000, 4500, 90.0, 45.0)
    velocity = codec.SetVelocity.from_units(-300.0, 12.34)
    assert (velocity.linear_mm_s, velocity.angular_centideg_s, velocity.angular_deg_s) == (-300, 1234, 12.34)
    geometry = codec.SetGeometry.from_units(20.0, 340.0)
    assert (geometry.ticks_per_mm, geometry.wheelbase_mm) == (20.0, 340.0)
    odometry = codec.OdometryReply(12345, -20, 15708, 1500)
    assert (odometry.x_mm, odometry.y_mm, odometry.heading_rad, odometry.timestamp_s) == (1234.5, -2.0, 1.5708, 1.5)
    status = codec.StatusReply(codec.FLAG_MOVING | codec.FLAG_WATCHDOG_ENABLED, 0b11, 24000, 1, -1)
    assert status.moving and status.watchdog_enabled and not status.velocity_mode
    assert status.fault_names == ("watchdog", "bumper")


def test_fault_names_and_bitmask() -> None:
    assert codec.fault_names(0) == ()
    assert codec.fault_names(1 << 15 | 1 << 7 | 1) == ("watchdog", "bit7", "other")
    assert codec.fault_bitmask({"watchdog", "bumper", "something new"}) == 0b11 | 1 << 15


def test_nak_describes_command_error_and_argument() -> None:
    text = codec.Nak(codec.Command.MOVE, codec.ErrorCode.OUT_OF_RANGE, 2).describe()
    assert "MOVE" in text and "OUT_OF_RANGE" in text and "speed_mm_s" in text
    assert "unknown error code 99" in codec.Nak(0x77, 99, 0).describe()


# -- refusing what does not fit -------------------------------------------------------------


@pytest.mark.parametrize("cls", [c for c in ALL_MESSAGES if c.LAYOUT])
def test_values_outside_their_field_are_refused(cls: type[codec.Message]) -> None:
    lows = [RANGES[code][0] for _, code in cls.LAYOUT]
    for index, (_, code) in enumerate(cls.LAYOUT):
        low, high = RANGES[code]
        for bad in (low - 1, high + 1, 1.5, "7", None, True):
            values = list(lows)
            values[index] = bad
            with pytest.raises(LimitViolation):
                cls(*values)


@pytest.mark.parametrize(
    "build",
    [
        lambda: codec.Move.from_units(math.nan, 100),
        lambda: codec.Move.from_units(1e12, 100),
        lambda: codec.Move.from_units(10, 70000),
        lambda: codec.Move.from_units(10, -1),
        lambda: codec.Turn.from_units(math.inf, 10),
        lambda: codec.SetVelocity.from_units(0, 400.0),  # 40000 centideg/s does not fit an int16
        lambda: codec.SetVelocity.from_units("fast", 0),
        lambda: codec.SetWatchdog.from_seconds(70.0),
        lambda: codec.SetGeometry.from_units(-1.0, 340.0),
        lambda: codec.encode_frame(256, 0x10),
        lambda: codec.encode_frame(0, 0x10, bytes(codec.MAX_DATA + 1)),
        lambda: codec.encode_request(0, codec.Ack()),
        lambda: codec.encode_reply(0, codec.Command.MOVE, codec.Ack()),
    ],
)
def test_unencodable_commands_raise_limit_violation(build) -> None:
    with pytest.raises(LimitViolation):
        build()


# -- framing, resynchronisation ------------------------------------------------------------------

SAMPLE_STREAM = [
    codec.encode_request(10, codec.Move.from_units(250.0, 200.0)),
    codec.encode_reply(10, codec.Command.MOVE, codec.MotionReply(1250)),
    codec.encode_request(11, codec.GetOdometry()),
    codec.encode_reply(11, codec.Command.GET_ODOMETRY, codec.OdometryReply(-0x80000000, 0x7FFFFFFF, -1, 0xFFFFFFFF)),
    codec.encode_reply(12, codec.Command.GET_STATUS, codec.StatusReply(0xFF, 0xFAFB, 0xFEFA, -0x0405FAFB, 0x7FFAFBFE)),
]


def test_frames_split_at_every_byte_boundary_decode_the_same() -> None:
    stream = b"".join(SAMPLE_STREAM)
    expected = decode_all([stream])
    assert [f.encode() for f in expected] == SAMPLE_STREAM
    for cut in range(len(stream) + 1):
        assert decode_all([stream[:cut], stream[cut:]]) == expected
    assert decode_all([bytes([b]) for b in stream]) == expected


@settings(max_examples=500, deadline=None)
@given(cuts=st.lists(st.integers(0, sum(map(len, SAMPLE_STREAM))), max_size=12))
def test_frames_split_anywhere_decode_the_same(cuts: list[int]) -> None:
    stream = b"".join(SAMPLE_STREAM)
    points = [0, *sorted(cuts), len(stream)]
    assert [f.encode() for f in decode_all([stream[a:b] for a, b in itertools.pairwise(points)])] == SAMPLE_STREAM


@settings(max_examples=1000, deadline=None)
@given(
    pieces=st.lists(st.tuples(st.binary(max_size=60), st.integers(0, 255), any_request()), min_size=1, max_size=6),
    tail=st.binary(max_size=60),
)
def test_decoder_resynchronises_after_garbage(pieces: list[tuple[bytes, int, codec.Message]], tail: bytes) -> None:
    frames = [codec.encode_request(seq, request) for _, seq, request in pieces]
    stream = b"".join(garbage + frame for (garbage, _, _), frame in zip(pieces, frames)) + tail
    decoder = codec.FrameDecoder()
    decoded = decoder.feed(stream)
    assert [f.encode() for f in decoded] == frames
    assert decoder.stats.frames == len(frames)


def test_garbage_that_looks_like_a_long_frame_does_not_swallow_the_next_frame() -> None:
    frame = codec.encode_request(3, codec.GetStatus())
    decoder = codec.FrameDecoder()
    # A start marker and a LEN promising 34 bytes, then silence, then a real frame.
    assert decoder.feed(b"\xfa\xfb\x22\x01") == []
    assert decoder.feed(frame) == [codec.Frame(3, codec.Command.GET_STATUS)]
    assert decoder.stats.framing_errors == 1 and decoder.buffered == 0


def test_every_single_byte_damage_is_detected_and_the_next_frame_recovered() -> None:
    damaged_frame = codec.encode_request(200, codec.Move.from_units(-1500.0, 300.0))
    next_frame = codec.encode_request(201, codec.GetStatus())
    for position in range(len(damaged_frame)):
        for flip in range(1, 256):
            mangled = bytearray(damaged_frame)
            mangled[position] ^= flip
            decoder = codec.FrameDecoder()
            assert decoder.feed(bytes(mangled) + next_frame) == [codec.Frame(201, codec.Command.GET_STATUS)]
        dropped = damaged_frame[:position] + damaged_frame[position + 1 :]
        assert codec.FrameDecoder().feed(dropped + next_frame) == [codec.Frame(201, codec.Command.GET_STATUS)]


def test_decoder_counts_crc_errors_and_garbage_and_reset_keeps_counters() -> None:
    good = codec.encode_request(1, codec.Stop())
    bad = bytearray(good)
    bad[5] ^= 0x01  # a CRC byte
    decoder = codec.FrameDecoder()
    assert decoder.feed(b"noise" + bytes(bad) + good) == [codec.Frame(1, codec.Command.STOP)]
    stats = decoder.stats
    assert stats.crc_errors == 1 and stats.frames == 1 and stats.garbage_bytes >= 5 + 1
    decoder.feed(good[:4])
    assert decoder.buffered == 4
    decoder.reset()
    assert decoder.buffered == 0 and decoder.stats.crc_errors == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=2000))
def test_decoder_buffer_stays_bounded(data: bytes) -> None:
    decoder = codec.FrameDecoder()
    for start in range(0, len(data), 97):
        decoder.feed(data[start : start + 97])
        assert decoder.buffered < codec.frame_size(codec.MAX_DATA)


# -- fuzz: nothing raises but ProtocolError -----------------------------------------------------------


@settings(max_examples=2000, deadline=None)
@given(chunks=st.lists(st.binary(max_size=80), max_size=8))
def test_fuzzed_bytes_never_crash_the_decoder(chunks: list[bytes]) -> None:
    decoder = codec.FrameDecoder()
    for chunk in chunks:
        for frame in decoder.feed(chunk):
            # Whatever comes out is a well-formed frame that was really in the input.
            assert frame.encode() in b"".join(chunks)
    assert decoder.feed("not bytes") == []  # type: ignore[arg-type]


@settings(max_examples=1000, deadline=None)
@given(cls=st.sampled_from(ALL_MESSAGES), payload=st.binary(max_size=40))
def test_fuzzed_payloads_raise_only_protocol_error(cls: type[codec.Message], payload: bytes) -> None:
    try:
        message = cls.decode(payload)
    except ProtocolError as exc:
        assert cls.__name__ in str(exc)
    else:
        assert message.encode() == payload


@settings(max_examples=1000, deadline=None)
@given(request_command=st.integers(0, 255), seq=st.integers(0, 255), command=st.integers(0, 255),
       payload=st.binary(max_size=34))
def test_fuzzed_frames_raise_only_protocol_error(request_command: int, seq: int, command: int, payload: bytes) -> None:
    frame = codec.Frame(seq, command, payload)
    for decode in (lambda: codec.decode_reply(request_command, frame), lambda: codec.decode_request(frame)):
        try:
            decode()
        except ProtocolError:
            pass


def test_non_bytes_payload_is_a_protocol_error() -> None:
    with pytest.raises(ProtocolError):
        codec.Move.decode(12345)  # type: ignore[arg-type]


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=300))
def test_fuzzed_bytes_never_crash_the_rig_receiver(data: bytes) -> None:
    receiver = labmate_emu.FrameReceiver()
    for index, byte in enumerate(data):
        receiver.push(byte, index * 0.001)
