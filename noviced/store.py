"""The persistent store: training sets, network weights and scalers in a data directory.

Layout of a data directory::

    manifest.json              what is stored: configuration fingerprint, and per network
                               its file, SHA-256, size, version, sample count, timestamps;
                               the manifest carries a SHA-256 of its own body too
    <name>-<sha256[:16]>.npz   one file per network (numpy .npz, no pickles): a JSON
                               metadata entry plus the arrays of ``Network.state()``
    .lock                      advisory lock held while saving (one writer at a time)
    samples.journal            every training-set change since the last save, appended and
                               fsynced as it happens (``noviced.journal``)

Atomicity: network files are content-addressed, so a save never overwrites a file the
current manifest refers to. A save writes each new network file (temporary file in the
same directory, flush, ``os.fsync``, ``os.replace``), fsyncs the directory, then replaces
``manifest.json`` the same way — that rename is the commit point — fsyncs the directory
again, and only then deletes files no manifest refers to. A crash at any moment leaves
either the old manifest with all its (untouched) files, or the new one with all of its
files complete on disk. Temporary files are never read. After the commit the journal
drops the records the new state holds; the samples collected between two saves are in
the journal, so a crash loses at most the one being written.

Loading verifies the manifest's own checksum and every file's size and SHA-256 before
parsing anything; any problem raises a ``StoreError`` naming the file and what is wrong,
and nothing is returned: a load is all or nothing.

``fingerprint(config)`` hashes the robot's configuration (ports, joint limits, camera
sizes ...). ``load(fingerprint)`` refuses state stored under another fingerprint with
``FingerprintMismatch`` unless ``adopt=True`` (continue from the old state and let online
training adapt it).
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import hashlib
import io
import json
import logging
import math
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from noviced import NovicedError
from noviced.journal import TMP_PREFIX, SampleJournal, atomic_write, fsync_dir
from noviced.nets import Network

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
STORE_FORMAT = "novice-store"
STORE_FORMAT_VERSION = 1
MAX_FILE_BYTES = 256 * 1024 * 1024  # far above any network; refuses absurd files before reading them
_NETWORK_FILE = re.compile(r"^([A-Za-z0-9][A-Za-z0-9_-]*)-([0-9a-f]{16})\.npz$")
_ARRAY_KEY = "__array__"
_META_KEY = "meta"


class StoreError(NovicedError):
    """Root of the store's errors; the message names the file and what is wrong."""


class NoStoredState(StoreError):
    """The data directory holds no saved state (no manifest)."""


class CorruptStore(StoreError):
    """A stored file is missing, truncated, altered or unreadable; nothing was loaded."""


class FingerprintMismatch(StoreError):
    """The stored state belongs to another robot configuration."""

    def __init__(self, message: str, stored: str, current: str) -> None:
        super().__init__(message)
        self.stored = stored
        self.current = current


# ---------------------------------------------------------------------------------------
# Configuration fingerprint
# ---------------------------------------------------------------------------------------


def _canonical(value: Any, where: str) -> Any:
    """JSON-ready, order-independent form of a configuration value."""
    if isinstance(value, Mapping):
        return {str(k): _canonical(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return [_canonical(v, f"{where}[{i}]") for i, v in enumerate(value.tolist())]
    if isinstance(value, (list, tuple)):
        return [_canonical(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, float)):
        number = float(value)
        if not math.isfinite(number):
            raise ValueError(f"configuration value {where} = {value!r} is not finite")
        # 340 and 340.0 are the same configuration: every number is hashed as a float.
        return number
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"configuration value {where} has unsupported type {type(value).__name__}")


def fingerprint(config: Mapping[str, Any]) -> str:
    """Stable SHA-256 (hex) of a configuration: independent of key order and int/float spelling."""
    canonical = _canonical(config, "config")
    text = json.dumps(canonical, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


# ---------------------------------------------------------------------------------------
# File helpers
# ---------------------------------------------------------------------------------------


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


def _manifest_digest(body: Mapping[str, Any]) -> str:
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


# ---------------------------------------------------------------------------------------
# Network <-> bytes
# ---------------------------------------------------------------------------------------


def _flatten(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(value, np.ndarray):
        key = f"a{len(arrays)}"
        arrays[key] = value
        return {_ARRAY_KEY: key}
    if isinstance(value, Mapping):
        return {str(k): _flatten(v, arrays) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_flatten(v, arrays) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _unflatten(value: Any, arrays: Mapping[str, np.ndarray]) -> Any:
    if isinstance(value, dict):
        if set(value) == {_ARRAY_KEY}:
            return arrays[value[_ARRAY_KEY]]
        return {k: _unflatten(v, arrays) for k, v in value.items()}
    if isinstance(value, list):
        return [_unflatten(v, arrays) for v in value]
    return value


def network_bytes(network: Network) -> bytes:
    """The .npz bytes of one network's state."""
    arrays: dict[str, np.ndarray] = {}
    meta = _flatten(network.state(), arrays)
    meta_bytes = json.dumps(meta, sort_keys=True, allow_nan=False).encode("utf-8")
    buffer = io.BytesIO()
    entries: dict[str, Any] = {_META_KEY: np.frombuffer(meta_bytes, dtype=np.uint8), **arrays}
    np.savez(buffer, **entries)
    return buffer.getvalue()


def network_from_bytes(data: bytes, label: str) -> Network:
    """Parse .npz bytes into a Network; every failure becomes CorruptStore naming ``label``."""
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
        meta_array = arrays.pop(_META_KEY)
        if meta_array.dtype != np.uint8 or meta_array.ndim != 1:
            raise ValueError("metadata entry is not a byte string")
        meta = json.loads(meta_array.tobytes().decode("utf-8"))
        if not isinstance(meta, dict):
            raise ValueError("metadata is not a JSON object")  # noqa: TRY004 - a malformed file is a ValueError, as above
        return Network.from_state(_unflatten(meta, arrays))
    except Exception as exc:  # numpy, zipfile, json and Network validation all fail differently
        raise CorruptStore(f"{label}: cannot be read as a NOVICE network ({type(exc).__name__}: {exc})") from exc


# ---------------------------------------------------------------------------------------
# The store
# ---------------------------------------------------------------------------------------


class Store:
    """Training sets + weights + scalers of NOVICE's networks in ``data_dir`` (see module doc).

    ``fingerprint`` (optional) is the default for ``save`` and ``load``.
    """

    def __init__(self, data_dir: str | os.PathLike[str], fingerprint: str | None = None) -> None:
        self.data_dir = Path(data_dir)
        self.fingerprint = fingerprint
        self.journal = SampleJournal(self.data_dir, fingerprint)

    @property
    def manifest_path(self) -> Path:
        return self.data_dir / MANIFEST

    def exists(self) -> bool:
        """True if a manifest is present (it may still turn out corrupt on ``load``)."""
        return self.manifest_path.is_file()

    # --- saving ---

    def save(self, networks: Iterable[Network] | Mapping[str, Network],
             fingerprint: str | None = None) -> dict[str, Any]:
        """Atomically replace the stored state by these networks; returns the new manifest body."""
        fp = fingerprint if fingerprint is not None else self.fingerprint
        if not fp:
            raise StoreError("save needs the configuration fingerprint "
                             "(Store(..., fingerprint=) or save(..., fingerprint=))")
        nets = list(networks.values()) if isinstance(networks, Mapping) else list(networks)
        names = [n.name for n in nets]
        if len(set(names)) != len(names):
            raise StoreError(f"two networks share a name: {names}")
        try:
            if not self.data_dir.is_dir():
                self.data_dir.mkdir(parents=True, exist_ok=True)
                fsync_dir(self.data_dir.parent)  # the new directory's own entry must survive a crash too
            # Versions before serializing: the snapshot holds at least every change up to them.
            saved_versions = {net.name: net.training_set.version for net in nets}
            with open(self.data_dir / ".lock", "a+b") as lock:
                fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
                try:
                    body = self._save_locked(nets, fp)
                    try:
                        self.journal.after_save(nets, saved_versions)
                    except OSError as exc:  # committed all the same: replay skips what the save holds
                        log.warning("%s: the journal was not compacted after the save (%s)", self.data_dir, exc)
                    return body
                finally:
                    fcntl.flock(lock.fileno(), fcntl.LOCK_UN)
        except StoreError:
            raise
        except OSError as exc:
            raise StoreError(f"{self.data_dir}: saving failed ({exc}); the previous state is intact") from exc

    def _save_locked(self, nets: list[Network], fp: str) -> dict[str, Any]:
        previous = self._read_manifest_quietly()
        generation = int(previous.get("generation", 0)) + 1 if previous else 1
        saved_at = _now()
        entries: dict[str, Any] = {}
        for net in nets:
            data = network_bytes(net)
            digest = hashlib.sha256(data).hexdigest()
            path = self.data_dir / f"{net.name}-{digest[:16]}.npz"
            if not self._file_matches(path, digest):
                atomic_write(path, data)
            old = (previous or {}).get("networks", {}).get(net.name, {})
            entries[net.name] = {
                "file": path.name,
                "sha256": digest,
                "bytes": len(data),
                "version": net.version,
                "samples": len(net.training_set),
                "steps_trained": net.steps_trained,
                "sizes": list(net.sizes),
                "saved_at": saved_at if old.get("sha256") != digest else old.get("saved_at", saved_at),
            }
        # Every new network file must be durable before the manifest that names it.
        fsync_dir(self.data_dir)
        body = {
            "format": STORE_FORMAT,
            "format_version": STORE_FORMAT_VERSION,
            "fingerprint": fp,
            "generation": generation,
            "saved_at": saved_at,
            "networks": entries,
        }
        manifest = {"body": body, "sha256": _manifest_digest(body)}
        atomic_write(self.manifest_path, json.dumps(manifest, indent=1, sort_keys=True).encode("ascii"))
        fsync_dir(self.data_dir)
        self._remove_unreferenced({e["file"] for e in entries.values()})
        log.info("saved %d networks to %s (generation %d)", len(entries), self.data_dir, generation)
        return body

    @staticmethod
    def _file_matches(path: Path, digest: str) -> bool:
        try:
            return hashlib.sha256(path.read_bytes()).hexdigest() == digest
        except FileNotFoundError:
            return False

    def _read_manifest_quietly(self) -> dict[str, Any] | None:
        try:
            return self.manifest()
        except StoreError:
            return None

    def _remove_unreferenced(self, keep: set[str]) -> None:
        # Only after the commit: files of the previous generation and leftovers of crashed saves.
        for entry in self.data_dir.iterdir():
            name = entry.name
            stale = name.startswith(TMP_PREFIX) or (_NETWORK_FILE.match(name) is not None and name not in keep)
            if stale:
                try:
                    entry.unlink()
                except OSError as exc:
                    if exc.errno != errno.ENOENT:
                        log.warning("could not remove stale %s: %s", entry, exc)

    # --- loading ---

    def manifest(self) -> dict[str, Any]:
        """The verified manifest body (fingerprint, generation, per-network entries)."""
        path = self.manifest_path
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            raise NoStoredState(f"{path}: no stored state (train the networks first)") from None
        except OSError as exc:
            raise CorruptStore(f"{path}: cannot be read ({exc})") from exc
        try:
            manifest = json.loads(raw.decode("ascii"))
            body = manifest["body"]
            digest = manifest["sha256"]
            if not isinstance(body, dict) or not isinstance(digest, str):
                raise ValueError("unexpected structure")  # noqa: TRY004 - handled below as a corrupt manifest
        except Exception as exc:
            raise CorruptStore(f"{path}: not a valid manifest ({type(exc).__name__}: {exc})") from exc
        if _manifest_digest(body) != digest:
            raise CorruptStore(f"{path}: manifest checksum does not match its contents (altered or damaged)")
        if body.get("format") != STORE_FORMAT or body.get("format_version") != STORE_FORMAT_VERSION:
            raise CorruptStore(f"{path}: unsupported store format {body.get('format')!r} "
                               f"version {body.get('format_version')!r} (this build reads {STORE_FORMAT_VERSION})")
        networks = body.get("networks")
        if not isinstance(networks, dict) or not isinstance(body.get("fingerprint"), str):
            raise CorruptStore(f"{path}: manifest lacks its fingerprint or network list")
        for name, entry in networks.items():
            if not (isinstance(entry, dict) and isinstance(entry.get("file"), str)
                    and isinstance(entry.get("sha256"), str) and isinstance(entry.get("bytes"), int)):
                raise CorruptStore(f"{path}: manifest entry for {name!r} is malformed")
            match = _NETWORK_FILE.match(entry["file"])
            if match is None or match.group(1) != name or not entry["sha256"].startswith(match.group(2)):
                raise CorruptStore(f"{path}: manifest entry for {name!r} names an unexpected file {entry['file']!r}")
        return body

    def load(self, fingerprint: str | None = None, *, adopt: bool = False,
             names: Iterable[str] | None = None) -> dict[str, Network]:
        """All stored networks (or ``names``) by name; all verified, or a StoreError and nothing.

        Raises ``FingerprintMismatch`` if the state was stored for another configuration,
        unless ``adopt=True``.
        """
        fp = fingerprint if fingerprint is not None else self.fingerprint
        if fp is None and not adopt:
            raise StoreError("load needs the configuration fingerprint "
                             "(Store(..., fingerprint=) or load(fingerprint)), "
                             "or adopt=True to take whatever is stored")
        body = self.manifest()
        stored_fp = body["fingerprint"]
        if stored_fp != fp:
            if not adopt:
                assert fp is not None  # refused above without adopt
                raise FingerprintMismatch(
                    f"{self.manifest_path}: the stored networks were trained for configuration {stored_fp[:12]} "
                    f"(saved {body.get('saved_at')}), this robot's configuration is {fp[:12]}: retrain, "
                    "or adapt from the stored state with adopt=True",
                    stored_fp, fp)
            log.warning("adopting networks stored for configuration %s under configuration %s; online training "
                        "will adapt them", stored_fp[:12], (fp or "unknown")[:12])
        entries = body["networks"]
        wanted = list(entries) if names is None else list(names)
        missing = [n for n in wanted if n not in entries]
        if missing:
            raise NoStoredState(f"{self.manifest_path}: no stored network named {missing} (stored: {sorted(entries)})")
        loaded: dict[str, Network] = {}
        for name in wanted:
            entry = entries[name]
            path = self.data_dir / entry["file"]
            data = self._read_verified(path, entry)
            net = network_from_bytes(data, str(path))
            if net.name != name:
                raise CorruptStore(f"{path}: holds network {net.name!r}, the manifest expects {name!r}")
            loaded[name] = net
        log.info("loaded %d networks from %s (generation %s)", len(loaded), self.data_dir, body.get("generation"))
        return loaded

    @staticmethod
    def _read_verified(path: Path, entry: Mapping[str, Any]) -> bytes:
        expected = int(entry["bytes"])
        try:
            size = path.stat().st_size
            if size > MAX_FILE_BYTES:
                raise CorruptStore(f"{path}: {size} bytes, larger than any network file can be")
            data = path.read_bytes()
        except FileNotFoundError:
            raise CorruptStore(f"{path}: missing (listed in the manifest)") from None
        except OSError as exc:
            raise CorruptStore(f"{path}: cannot be read ({exc})") from exc
        if len(data) != expected:
            what = "truncated" if len(data) < expected else "longer than recorded"
            raise CorruptStore(f"{path}: {what}: {len(data)} bytes, the manifest records {expected}")
        digest = hashlib.sha256(data).hexdigest()
        if digest != entry["sha256"]:
            raise CorruptStore(f"{path}: checksum mismatch (SHA-256 {digest[:16]}..., manifest "
                               f"{str(entry['sha256'])[:16]}...): the file is damaged or was changed")
        return data


__all__ = [
    "MANIFEST",
    "CorruptStore",
    "FingerprintMismatch",
    "NoStoredState",
    "Store",
    "StoreError",
    "fingerprint",
    "network_bytes",
    "network_from_bytes",
]
