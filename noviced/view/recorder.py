"""The MCAP recorder: every message on a ``ViewChannels`` context, written to files in one
directory with the foxglove SDK's MCAP writer.

- Files: ``<directory>/<name>.mcap``, then ``<name>.1.mcap``, ``<name>.2.mcap`` ... as it
  rotates; an existing file is never overwritten (the next free number is taken).
- Rotation: a new file once the current one holds ``max_file_bytes`` or is ``max_file_age_s``
  old. The new file is opened before the old one is closed, so a message at the boundary is
  in one file or both, never in neither.
- Chunks are finished every ``flush_s``: a killed daemon leaves a file whose complete chunks
  an MCAP reader reads (everything but the last ``flush_s`` or so; ``replay.read`` does).
  They are LZ4-compressed: the SDK's writer compresses and writes a chunk, and takes its
  messages, with the interpreter lock held, so every thread of the daemon (the control loop,
  the e-stop) waits while it does. Its default, multithreaded zstd, made the control loop's
  lateness p99 3.2 ms against 0.8 without the recording; LZ4 none measurable, for files 4 %
  larger (``bench.view_cost``).
- Disk budget: after each rotation and at start, the oldest ``*.mcap`` files of the directory
  are deleted while all of them together exceed ``budget_bytes`` (never the file being
  written).
- A failed write (a full disk, a removed directory) stops the recording at the next flush,
  where the writer reports it: the writer is let go, ``status()`` carries the error for
  ``state/health``, and nothing else changes: the taps that feed the channels never see the
  error (the SDK drops a message it cannot write), so the robot goes on.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions, MCAPWriter

from noviced.view import ViewError
from noviced.view.channels import ViewChannels

log = logging.getLogger(__name__)

SUFFIX = ".mcap"
METADATA_NAME = "noviced"  # the metadata record each file opens with: robot, file_index, opened_utc
_TICK_S = 0.1  # how often the recorder's thread looks at the clock and the file
_FULL_BYTES = 1 << 20  # a filesystem with less free than this (a chunk's worth) is full


class _File:
    """The file being written: its path, and its size as the filesystem reports it. The SDK's
    writer opens the path itself (a Python file object there would be called back from the
    writer with its lock held, and a flush on another thread waits for that lock holding
    the GIL: a deadlock, met in the first try)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.bytes = 0

    def size(self) -> int:
        try:
            self.bytes = self.path.stat().st_size
        except OSError:
            pass
        return self.bytes


class Recorder:
    """Records ``channels`` to MCAP files in ``directory`` (created if missing) from
    ``start()`` to ``close()``; ``status()`` says how it goes."""

    def __init__(self, channels: ViewChannels, directory: str | os.PathLike[str], *, name: str = "session",
                 robot: str = "novice",
                 max_file_bytes: int = 256 << 20, max_file_age_s: float = 3600.0, budget_bytes: int = 4 << 30,
                 flush_s: float = 1.0, chunk_bytes: int = 1 << 20) -> None:
        if not name or "/" in name or name.startswith("."):
            raise ViewError(f"recording name {name!r}: a plain file name, not a path")
        self.channels = channels
        self.robot = robot
        self.directory = Path(directory)
        self.name = name
        self.max_file_bytes = int(max_file_bytes)
        self.max_file_age_s = float(max_file_age_s)
        self.budget_bytes = int(budget_bytes)
        self.flush_s = float(flush_s)
        self._options = MCAPWriteOptions(chunk_size=int(chunk_bytes), compression=MCAPCompression.Lz4)  # see above
        self._lock = threading.Lock()
        self._writer: MCAPWriter | None = None
        self._file: _File | None = None
        self._opened_at = 0.0
        self._next_index = 0
        self.files: list[Path] = []  # written by this recorder, in order
        self.deleted: list[Path] = []  # deleted for the budget
        self.error: str | None = None
        self.flushes = 0  # chunks finished by the periodic flush, over all files
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle ------------------------------------------------------------------------
    def start(self) -> None:
        """Open the first file and start the thread that flushes, rotates and keeps the
        budget. Raises ViewError if the directory or the first file cannot be made."""
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ViewError(f"recording directory {self.directory}: {exc.strerror or exc}") from exc
        with self._lock:
            self._open_next()
        self._keep_budget()
        self._thread = threading.Thread(target=self._run, name="noviced-recorder", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Finish the current file (its summary written: a complete MCAP) and stop."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        with self._lock:
            self._finish(self._writer, self._file)
            self._writer = self._file = None

    @property
    def recording(self) -> bool:
        return self._writer is not None

    def status(self) -> dict[str, Any]:
        """For ``state/health``: whether it records, to which file, how much, how many
        periodic flushes (each one a point up to which a killed daemon's file reads), and the
        error that stopped it."""
        with self._lock:
            current = self._file
            return {"recording": self._writer is not None, "directory": str(self.directory),
                    "file": None if current is None else str(current.path),
                    "file_bytes": None if current is None else current.bytes,
                    "files": len(self.files), "flushes": self.flushes, "deleted_for_budget": len(self.deleted),
                    "error": self.error}

    # -- internals ------------------------------------------------------------------------
    def _path(self, index: int) -> Path:
        return self.directory / (f"{self.name}{SUFFIX}" if index == 0 else f"{self.name}.{index}{SUFFIX}")

    def _open_next(self) -> None:
        """Open the next free file and attach its writer (under the lock)."""
        path = self._path(self._next_index)
        while path.exists():
            self._next_index += 1
            path = self._path(self._next_index)
        self._next_index += 1
        try:
            # allow_overwrite=False: the writer refuses a file that appeared since the check.
            writer = foxglove.open_mcap(path, context=self.channels.context, writer_options=self._options)
        except Exception as exc:
            raise ViewError(f"recording file {path}: {_reason(path, exc)}") from exc
        file = _File(path)
        # Which robot: what ``novice replay`` republishes under.
        writer.write_metadata(METADATA_NAME, {"robot": self.robot, "file_index": str(self._next_index - 1),
                                              "opened_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        previous, previous_file = self._writer, self._file
        self._writer, self._file, self._opened_at = writer, file, time.monotonic()
        self.files.append(path)
        log.info("recording to %s", path)
        if previous is not None:
            self._finish(previous, previous_file)

    def _finish(self, writer: MCAPWriter | None, file: _File | None) -> None:
        if writer is None or file is None:
            return
        try:
            writer.close()
        except Exception as exc:  # noqa: BLE001 - the SDK raises RuntimeError for an I/O failure
            if self.error is None:
                log.warning("recording %s: closing: %s", file.path, _reason(file.path, exc))

    def _run(self) -> None:
        flushed = time.monotonic()
        while not self._stop.wait(_TICK_S):
            rotated = False
            with self._lock:
                writer, file = self._writer, self._file
                if writer is None or file is None:
                    continue
                now = time.monotonic()
                try:
                    if now - flushed >= self.flush_s:
                        # After a failed write the writer refuses every call: this is where
                        # a full disk shows.
                        writer.flush()
                        flushed = now
                        self.flushes += 1
                    if file.size() >= self.max_file_bytes or now - self._opened_at >= self.max_file_age_s:
                        self._open_next()
                        rotated = True
                except ViewError as exc:
                    self._fail(str(exc))
                except Exception as exc:  # noqa: BLE001 - the SDK raises RuntimeError for an I/O failure
                    self._fail(f"recording {file.path}: {_reason(file.path, exc)}")
            if rotated:
                self._keep_budget()

    def _fail(self, message: str) -> None:
        """Stop recording (under the lock): let the writer go, keep the error."""
        if self.error is None:
            log.error("%s; recording stopped (the robot goes on)", message)
        self.error = self.error or message
        writer, file = self._writer, self._file
        self._writer = self._file = None
        self._finish(writer, file)

    def _keep_budget(self) -> None:
        with self._lock:
            current = None if self._file is None else self._file.path
        try:
            entries = [(p.stat().st_mtime, p.stat().st_size, p) for p in self.directory.glob(f"*{SUFFIX}")]
        except OSError as exc:
            log.warning("recording budget: %s", exc)
            return
        entries.sort()
        total = sum(size for _, size, _ in entries)
        for _, size, path in entries:
            if total <= self.budget_bytes:
                break
            if path == current:
                continue
            try:
                path.unlink()
            except OSError as exc:
                log.warning("recording budget: could not delete %s: %s", path, exc)
                continue
            total -= size
            self.deleted.append(path)
            log.info("recording budget (%d bytes): deleted %s", self.budget_bytes, path)


def _reason(path: Path, exc: Exception) -> str:
    """Why writing ``path`` failed: the SDK says only that a write failed, so a filesystem
    with (next to) nothing left is named as full."""
    try:
        stat = os.statvfs(path.parent)
    except OSError:
        return str(exc)
    free = stat.f_bavail * stat.f_frsize
    if free < _FULL_BYTES:
        return f"the disk is full ({free} bytes free on {path.parent}): {exc}"
    return str(exc)
