"""Reading recordings back: ``read`` streams a recording's messages in file order with the
``mcap`` reader, up to its last complete chunk (a file a killed daemon left has no summary
and a last chunk whose length was never written: the messages before it are all there);
``robot_of`` says which robot it recorded; ``image_data`` takes the JPEG out of a recorded
``foxglove.CompressedImage``; ``republish`` puts a recording back on the bus as the daemon
published it (``novice replay``), at the recorded pace or faster."""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.records import Message, Metadata
from mcap.stream_reader import StreamReader

from noviced.bus.session import JSON
from noviced.view import ViewError
from noviced.view.recorder import METADATA_NAME

log = logging.getLogger(__name__)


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
    data = [value for number, value in protobuf_fields(compressed_image) if number == 2]
    if not data:
        raise ViewError("a CompressedImage without data")
    return data[-1]  # protobuf: the last occurrence of a field wins


def protobuf_fields(message: bytes) -> list[tuple[int, bytes]]:
    """The length-delimited fields of a protobuf message as (field number, bytes), in order,
    a repeated field once per occurrence; varint and fixed fields are stepped over. Enough to
    read the foxglove messages' bytes, strings and nested messages without protobuf."""
    fields: list[tuple[int, bytes]] = []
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
            fields.append((number, message[at:at + length]))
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


def robot_of(path: str | os.PathLike[str]) -> str | None:
    """The robot a recording is of (its ``noviced`` metadata record), None if it says none."""
    try:
        with open(path, "rb") as stream:
            for record in StreamReader(stream).records:
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    return record.metadata.get("robot")
                if isinstance(record, Message):
                    return None  # the recorder writes it before any message
    except OSError as exc:
        raise ViewError(f"recording {path}: {exc.strerror or exc}") from exc
    except (McapError, EOFError, ValueError):
        return None
    return None


Publish = Callable[[str, bytes, str], None]  # (key suffix, payload, encoding), as Bus.publish_bytes


def republish(path: str | os.PathLike[str], publish: Publish, *, speed: float = 1.0,
              stop: threading.Event | None = None) -> dict[str, int]:
    """Publish the recording's state topics, camera frames and job records as the daemon
    published them (``state/<topic>`` and ``job/<id>`` as JSON, ``camera/<side>`` as JPEG),
    paced by their log times divided by ``speed`` (``speed`` <= 0: as fast as possible).
    Commands, the log, annotations, transforms and the rig's truth are not republished: they
    were never on the bus. Returns the count per key prefix."""
    stop = stop if stop is not None else threading.Event()
    counts: dict[str, int] = {}
    first_ns: int | None = None
    started = time.monotonic()
    for message in read(path):
        if stop.is_set():
            break
        key, payload, encoding = _bus_form(message)
        if key is None:
            continue
        if first_ns is None:
            first_ns = message.log_time_ns
        if speed > 0:
            due = started + (message.log_time_ns - first_ns) / 1e9 / speed
            pause = due - time.monotonic()
            if pause > 0 and stop.wait(pause):
                break
        publish(key, payload, encoding)
        prefix = key.split("/", 1)[0]
        counts[prefix] = counts.get(prefix, 0) + 1
    return counts


def _bus_form(message: RecordedMessage) -> tuple[str | None, bytes, str]:
    topic = message.topic
    if topic.startswith("/state/"):
        return topic[1:], message.data, JSON
    if topic in ("/camera/left", "/camera/right"):
        return topic[1:], image_data(message.data), "image/jpeg"
    if topic == "/jobs":
        try:
            job = json.loads(message.data)
            return f"job/{int(job['id'])}", message.data, JSON
        except (ValueError, KeyError, TypeError):
            log.warning("a job record without an id in %s: skipped", topic)
    return None, b"", ""
