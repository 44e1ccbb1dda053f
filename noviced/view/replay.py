"""Reading recordings back: ``read`` streams a recording's messages in file order with the
``mcap`` reader, up to its last complete chunk (a file a killed daemon left has no summary
and a last chunk whose length was never written: the messages before it are all there);
``image_data`` takes the JPEG out of a recorded ``foxglove.CompressedImage``."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader

from noviced.view import ViewError


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    log_time_ns: int
    schema: str  # the schema's name, "" for schemaless JSON
    encoding: str  # the channel's message encoding: "json", "protobuf"
    data: bytes


@dataclass
class ReadResult:
    """What ``read`` found past its messages: ``complete`` when the file ended properly
    (its footer read), else why reading stopped early."""

    complete: bool = False
    stopped: str | None = None


def read(path: str | os.PathLike[str], result: ReadResult | None = None) -> Iterator[RecordedMessage]:
    """Every message of the recording at ``path`` in file order (the order it was written).
    A truncated end stops the iteration quietly and is said in ``result.stopped``; a file
    that is not MCAP at all raises ViewError."""
    result = result if result is not None else ReadResult()
    where = Path(path)
    try:
        stream = open(where, "rb")  # noqa: SIM115 - closed in the finally below, after the last yield
    except OSError as exc:
        raise ViewError(f"recording {where}: {exc.strerror or exc}") from exc
    try:
        reader = NonSeekingReader(stream, validate_crcs=True)
        messages = reader.iter_messages(log_time_order=False)
        seen = 0
        while True:
            try:
                schema, channel, message = next(messages)
            except StopIteration:
                result.complete = True
                return
            except (McapError, EOFError, ValueError) as exc:
                if seen == 0 and stream.tell() <= 16:
                    raise ViewError(f"recording {where}: not an MCAP file ({exc})") from exc
                result.stopped = f"{type(exc).__name__}: {exc}"
                return
            seen += 1
            yield RecordedMessage(channel.topic, message.log_time, schema.name if schema is not None else "",
                                  channel.message_encoding, bytes(message.data))
    finally:
        stream.close()


def image_data(compressed_image: bytes) -> bytes:
    """Field 2 (``data``) of a protobuf-encoded ``foxglove.CompressedImage``."""
    data = _length_delimited(compressed_image).get(2)
    if data is None:
        raise ViewError("a CompressedImage without data")
    return data


def _length_delimited(message: bytes) -> dict[int, bytes]:
    """The length-delimited fields of a protobuf message by field number (the last of each);
    varint and fixed fields are stepped over. Enough for the image, without protobuf."""
    fields: dict[int, bytes] = {}
    at = 0
    while at < len(message):
        key, at = _varint(message, at)
        number, wire = key >> 3, key & 7
        if wire == 0:
            _, at = _varint(message, at)
        elif wire == 1:
            at += 8
        elif wire == 2:
            length, at = _varint(message, at)
            if at + length > len(message):
                raise ViewError("a truncated protobuf message")
            fields[number] = message[at:at + length]
            at += length
        elif wire == 5:
            at += 4
        else:
            raise ViewError(f"protobuf wire type {wire} is not read here")
    return fields


def _varint(data: bytes, at: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if at >= len(data):
            raise ViewError("a truncated protobuf varint")
        byte = data[at]
        at += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, at
        shift += 7
