"""The sample journal: every change to a training set, durable the moment it is made.

The store (``noviced.store``) writes whole networks, which takes a while, so it is done now
and then (after training, on ``save``, at shutdown). Between two saves the samples the robot
collects live only in memory; a crash (kill -9, power loss) would lose every one of them.
The journal closes that gap: each ``TrainingSet`` change (a sample added, samples discarded)
is appended to ``samples.journal`` in the data directory and fsynced before the call that
made it returns. On start the controller loads the last saved state, then replays the
journal on top of it; after a save, the records the snapshot already holds are dropped.

File format (text, one record per line)::

    novice-journal 1 <configuration fingerprint>
    <crc32 of the JSON, 8 hex digits> <JSON record>

A record is ``{"net": name, "v": version, "op": "add", "x": [...], "y": [...], "src": ...,
"t": unix time}``, ``{..., "op": "discard_near", "x": [...], "r": radius}`` or
``{..., "op": "discard_older_than", "stamp": n}``; ``v`` is the training set's version once
the change is made (``TrainingSet.version`` counts changes). Replay applies a record only to
a set at version ``v - 1``: a record the snapshot already holds (``v`` at or below the set's
version) is skipped, so saving needs no pause in sample collection. A torn last line is
what a crash in the middle of an append leaves: it is the in-flight sample, the one change
that may be lost, and it is dropped with a warning. A damaged line anywhere else stops the
replay there; the journal is kept aside as ``samples.journal.damaged-<time>`` (nothing is
deleted) and the error names the line. Saving networks the journal was not replayed into
(a controller that never loaded) sets it aside as ``.superseded-<time>``.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import secrets
import threading
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from noviced.nets import Network, TrainingSet

log = logging.getLogger(__name__)

JOURNAL = "samples.journal"
HEADER = "novice-journal 1"
MAX_LINE_BYTES = 64 * 1024  # far above any record; a longer line is damage, not a sample
TMP_PREFIX = ".tmp-"  # temporary files of atomic writes (never read; the store removes leftovers)


@dataclass
class Replay:
    """What ``SampleJournal.replay`` did."""

    applied: int = 0  # records applied on top of the loaded state
    skipped: int = 0  # records the loaded state already held
    torn: bool = False  # the last line was incomplete (a crash mid-append): dropped
    problems: list[str] = field(default_factory=list)  # what stopped or limited the replay

    def __str__(self) -> str:
        text = f"{self.applied} journal records replayed, {self.skipped} already saved"
        if self.torn:
            text += ", 1 torn record dropped"
        return text + "".join(f"; {p}" for p in self.problems)


def fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, data: bytes) -> None:
    """Temp file in the same directory, flush, fsync, rename over ``path``. Caller fsyncs the dir."""
    tmp = path.with_name(f"{TMP_PREFIX}{path.name}-{os.getpid()}-{secrets.token_hex(4)}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _line(record: Mapping[str, Any]) -> bytes:
    body = json.dumps(record, separators=(",", ":"), allow_nan=False)
    return f"{zlib.crc32(body.encode()):08x} {body}\n".encode()


def _parse(line: bytes) -> dict[str, Any]:
    """One record line (without its newline); ValueError naming what is wrong."""
    if len(line) > MAX_LINE_BYTES:
        raise ValueError(f"{len(line)} bytes, longer than any record")
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError:
        raise ValueError("not ASCII") from None
    crc, _, body = text.partition(" ")
    if len(crc) != 8 or not body:
        raise ValueError("no checksum")
    try:
        expected = int(crc, 16)
    except ValueError:
        raise ValueError(f"checksum {crc!r} is not hexadecimal") from None
    if zlib.crc32(body.encode()) != expected:
        raise ValueError("checksum mismatch")
    record = json.loads(body)
    if not isinstance(record, dict) or not isinstance(record.get("net"), str) or not isinstance(record.get("v"), int) \
            or record.get("op") not in ("add", "discard_near", "discard_older_than"):
        raise ValueError("not a journal record")
    return record


def _apply(ts: TrainingSet, record: Mapping[str, Any]) -> None:
    op = record["op"]
    if op == "add":
        ts.add(record["x"], record["y"], str(record.get("src", "")), when=float(record["t"]))
    elif op == "discard_near":
        ts.discard_near(record["x"], float(record["r"]))
    else:
        ts.discard_older_than(int(record["stamp"]))


class SampleJournal:
    """``samples.journal`` in ``data_dir``: attach networks to record their changes, replay
    after a load, compact after a save. Thread-safe."""

    def __init__(self, data_dir: str | os.PathLike[str], fingerprint: str | None, fsync: bool = True) -> None:
        self.path = Path(data_dir) / JOURNAL
        self.fingerprint = fingerprint or "-"
        self.fsync = fsync
        self.records_written = 0
        self.error: str | None = None  # the last append failure (disk full ...), until one succeeds
        self._lock = threading.Lock()
        self._file: Any = None
        self._attached: dict[str, int] = {}  # network name -> id() of the network recorded

    # --- recording ---

    def attach(self, networks: Iterable[Network]) -> None:
        """Record every later change to these networks' training sets."""
        for net in networks:
            net.training_set.on_change = lambda change, name=net.name: self._append(name, change)
            self._attached[net.name] = id(net)

    def detach(self, networks: Iterable[Network]) -> None:
        for net in networks:
            net.training_set.on_change = None
            self._attached.pop(net.name, None)

    def has_records(self) -> bool:
        """True if the journal holds anything past its header line."""
        try:
            with open(self.path, "rb") as f:
                f.readline()
                return bool(f.readline())
        except FileNotFoundError:
            return False

    def after_save(self, networks: Iterable[Network], saved_versions: Mapping[str, int]) -> None:
        """A save of ``networks`` committed: drop what it holds from the journal. If the
        journal is not recording these very networks, its records belong to another state
        that the save has just replaced: it is set aside (kept, never deleted)."""
        nets = list(networks)
        if all(self._attached.get(net.name) == id(net) for net in nets):
            self.compact(saved_versions)
        elif self.has_records():
            with self._lock:
                self._set_aside("the journal's records were not loaded into the networks just saved",
                                kind="superseded")

    def _open(self) -> Any:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._drop_torn_tail()
            fresh = not self.path.exists() or self.path.stat().st_size == 0
            self._file = open(self.path, "ab")  # noqa: SIM115 - the journal's append handle, closed by close()
            if fresh:
                self._file.write(f"{HEADER} {self.fingerprint}\n".encode())
        return self._file

    def _drop_torn_tail(self) -> None:
        """Cut an incomplete last line (a crash mid-append), so the next record starts clean."""
        try:
            with open(self.path, "r+b") as f:
                size = f.seek(0, os.SEEK_END)
                if not size:
                    return
                f.seek(max(0, size - MAX_LINE_BYTES))
                tail = f.read()
                if tail.endswith(b"\n"):
                    return
                cut = tail.rfind(b"\n")
                f.truncate(size - len(tail) + cut + 1 if cut >= 0 else 0)
                f.flush()
                os.fsync(f.fileno())
        except FileNotFoundError:
            pass

    def _append(self, name: str, change: Mapping[str, Any]) -> None:
        record = {"net": name, **{k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in change.items()}}
        data = _line(record)
        with self._lock:
            try:
                f = self._open()
                f.write(data)
                f.flush()
                if self.fsync:
                    os.fsync(f.fileno())
                self.records_written += 1
                if self.error is not None:
                    log.warning("the sample journal %s is writable again", self.path)
                self.error = None
            except OSError as exc:
                if self.error is None:
                    log.error("the sample journal %s cannot be written (%s): samples since the last save "
                              "exist only in memory until it can", self.path, exc)
                self.error = str(exc)

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None

    # --- replaying and compacting ---

    def _read(self) -> tuple[str | None, list[bytes], bool]:
        """(the header's fingerprint, complete record lines, whether the last line was torn)."""
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return None, [], False
        lines = raw.split(b"\n")
        torn = lines[-1] != b""  # a complete file ends with a newline
        lines = lines[:-1]
        if not lines:
            return None, [], torn
        header = lines[0].decode("ascii", "replace")
        if not header.startswith(HEADER + " "):
            raise ValueError(f"{self.path}: line 1 is not a journal header ({header[:40]!r})")
        return header[len(HEADER) + 1:], lines[1:], torn

    def replay(self, networks: Iterable[Network]) -> Replay:
        """Apply the journal's records to these networks (their sets as loaded from the
        store, or fresh ones if nothing was saved). Call before ``attach``."""
        by_name = {net.name: net for net in networks}
        result = Replay()
        with self._lock:
            try:
                stored_fp, lines, torn = self._read()
            except ValueError as exc:
                result.problems.append(str(exc))
                self._set_aside(str(exc))
                return result
            if stored_fp is not None and stored_fp != self.fingerprint:
                problem = (f"{self.path} was written under configuration {stored_fp[:12]}, this one is "
                           f"{self.fingerprint[:12]}: not replayed")
                result.problems.append(problem)
                self._set_aside(problem)
                return result
            result.torn = torn
            if torn:
                log.warning("%s: the last record is incomplete (a crash while writing it): dropped", self.path)
                self._drop_torn_tail()
            gaps: set[str] = set()
            for number, line in enumerate(lines, start=2):
                try:
                    record = _parse(line)
                except ValueError as exc:
                    problem = f"{self.path} line {number} is damaged ({exc}): later records not replayed"
                    result.problems.append(problem)
                    self._set_aside(problem)
                    break
                net = by_name.get(record["net"])
                if net is None or record["net"] in gaps:
                    continue
                ts = net.training_set
                if record["v"] <= ts.version:
                    result.skipped += 1
                    continue
                if record["v"] != ts.version + 1:
                    gaps.add(record["net"])
                    result.problems.append(f"{record['net']}: journal record for version {record['v']} follows "
                                           f"version {ts.version}: records missing, later ones not replayed")
                    continue
                try:
                    _apply(ts, record)
                except (KeyError, TypeError, ValueError) as exc:
                    gaps.add(record["net"])
                    result.problems.append(f"{self.path} line {number}: cannot be applied ({exc})")
                    continue
                result.applied += 1
        if result.applied or result.problems:
            log.info("%s", result)
        return result

    def _set_aside(self, why: str, kind: str = "damaged") -> None:
        """Keep a journal that cannot be (fully) replayed, as ``samples.journal.<kind>-<time>``
        (never delete it); the next record starts a new one."""
        stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S%fZ")
        target = self.path.with_name(f"{JOURNAL}.{kind}-{stamp}")
        if self._file is not None:
            self._file.close()
            self._file = None
        try:
            os.replace(self.path, target)
            log.error("%s; kept as %s", why, target)
        except OSError as exc:
            log.error("%s; could not set it aside (%s)", why, exc)

    def compact(self, saved_versions: Mapping[str, int]) -> int:
        """Drop the records a save holds (``saved_versions``: network name -> training-set
        version at or below which the saved snapshot has every change); returns how many
        records remain. Atomic: a crash leaves the old journal or the new one."""
        with self._lock:
            try:
                stored_fp, lines, _ = self._read()
            except ValueError:
                return -1  # replay sets a damaged journal aside; nothing to compact here
            kept: list[bytes] = []
            for line in lines:
                try:
                    record = _parse(line)
                except ValueError:
                    kept.append(line)  # not ours to judge here: replay reports it
                    continue
                saved = saved_versions.get(record["net"])
                if saved is None or record["v"] > saved:
                    kept.append(line)
            if stored_fp is None and not kept:
                return 0
            data = f"{HEADER} {self.fingerprint}\n".encode() + b"".join(line + b"\n" for line in kept)
            if self._file is not None:  # appends (none meanwhile: the lock is held) go to the new file
                self._file.close()
                self._file = None
            atomic_write(self.path, data)
            fsync_dir(self.path.parent)
            return len(kept)
