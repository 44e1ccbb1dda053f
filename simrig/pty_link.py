"""A serial line emulated on a pseudo-terminal, with line timing, faults and unplugging.

The device emulator owns the PTY master; a driver (or a person with miniterm)
opens the slave through a stable symlink, the way udev names real ports. The
link paces what the device sends at the configured baud rate (10 bits a byte,
8N1), stamps what the host sends with the time it would have arrived on a real
wire, and can corrupt or drop bytes in either direction at a seeded rate, independently
byte by byte or in bursts (a run of several bytes with bits flipped, dropped or
delivered twice, as a loose connector or a motor's interference does).
``unplug()`` closes the PTY (the host's port starts failing with EIO) and
``replug()`` makes a new one behind the same symlink.
"""

from __future__ import annotations

import logging
import os
import random
import select
import threading
import time
import tty
from dataclasses import dataclass

log = logging.getLogger(__name__)


@dataclass
class FaultCounts:
    """Ground truth of the faults the link injected, per direction."""

    rx_corrupted: int = 0  # host -> device
    rx_dropped: int = 0
    rx_duplicated: int = 0
    tx_corrupted: int = 0  # device -> host
    tx_dropped: int = 0
    tx_duplicated: int = 0
    bursts: int = 0  # bursts begun, both directions
    tx_overflow: int = 0  # host not reading: its input buffer was full


class PtyLink:
    """The device end of an emulated serial line.

    ``read`` returns ``(byte, arrival_time)`` pairs, where ``arrival_time`` is
    the host-monotonic time the byte would have finished arriving at
    ``baud``, so an emulator can model a receiver that is slower than the line.
    """

    def __init__(self, link_path: str, baud: int = 9600, seed: int = 0) -> None:
        self.link_path = link_path
        self.baud = baud
        self.byte_time = 10.0 / baud
        self.faults = FaultCounts()
        self.corrupt_rate = {"rx": 0.0, "tx": 0.0}
        self.drop_rate = {"rx": 0.0, "tx": 0.0}
        self.burst_rate = {"rx": 0.0, "tx": 0.0}
        self.burst_bytes = 6
        self._burst_left = {"rx": 0, "tx": 0}
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        self._master: int | None = None
        self._slave: int | None = None
        self._last_arrival = 0.0
        self._tx_free_at = 0.0
        self.generation = 0
        self._open()

    # -- lifecycle -------------------------------------------------------
    def _open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        tmp = f"{self.link_path}.tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.link_path)
        self._master, self._slave = master, slave
        self.generation += 1
        log.debug("%s -> %s", self.link_path, os.ttyname(slave))

    def _close_fds(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def unplug(self) -> None:
        """Remove the device: the symlink disappears and the host's open port fails."""
        with self._lock:
            if self._master is None:
                return
            self._close_fds()
            if os.path.lexists(self.link_path):
                os.unlink(self.link_path)
        log.info("unplugged %s", self.link_path)

    def replug(self) -> None:
        with self._lock:
            if self._master is None:
                self._open()
        log.info("replugged %s", self.link_path)

    def close(self) -> None:
        with self._lock:
            self._close_fds()
            for path in (self.link_path, f"{self.link_path}.tmp"):
                if os.path.lexists(path):
                    os.unlink(path)

    # -- faults ----------------------------------------------------------
    def set_faults(self, corrupt: float = 0.0, drop: float = 0.0, direction: str = "both", burst: float = 0.0,
                   burst_bytes: int = 6) -> None:
        """Corrupt / drop each byte with the given probability; direction 'rx', 'tx' or 'both'.
        ``burst``: the probability that a burst begins at a byte; it damages the next 2 to
        ``burst_bytes`` bytes, each one's bits flipped, dropped or delivered twice (one in three)."""
        for rate in (corrupt, drop, burst):
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"fault rate {rate!r} outside 0..1")
        if not isinstance(burst_bytes, int) or not 2 <= burst_bytes <= 64:
            raise ValueError(f"burst_bytes {burst_bytes!r} outside 2..64")
        directions = ("rx", "tx") if direction == "both" else (direction,)
        for d in directions:
            if d not in ("rx", "tx"):
                raise ValueError(f"direction must be rx, tx or both, got {direction!r}")
            self.corrupt_rate[d] = corrupt
            self.drop_rate[d] = drop
            self.burst_rate[d] = burst
        self.burst_bytes = burst_bytes

    def _count(self, direction: str, what: str) -> None:
        name = f"{direction}_{what}"
        setattr(self.faults, name, getattr(self.faults, name) + 1)

    def _mangle(self, data: bytes, direction: str) -> bytes:
        corrupt, drop = self.corrupt_rate[direction], self.drop_rate[direction]
        if self.burst_rate[direction] or self._burst_left[direction]:
            data = self._burst(data, direction)
        if not corrupt and not drop:
            return data
        out = bytearray()
        for byte in data:
            roll = self._rng.random()
            if roll < drop:
                setattr(self.faults, f"{direction}_dropped", getattr(self.faults, f"{direction}_dropped") + 1)
                continue
            if roll < drop + corrupt:
                byte ^= self._rng.randrange(1, 256)
                setattr(
                    self.faults, f"{direction}_corrupted", getattr(self.faults, f"{direction}_corrupted") + 1
                )
            out.append(byte)
        return bytes(out)

    def _burst(self, data: bytes, direction: str) -> bytes:
        out = bytearray()
        for byte in data:
            if not self._burst_left[direction] and self._rng.random() < self.burst_rate[direction]:
                self._burst_left[direction] = self._rng.randint(2, self.burst_bytes)
                self.faults.bursts += 1
            if not self._burst_left[direction]:
                out.append(byte)
                continue
            self._burst_left[direction] -= 1
            kind = self._rng.randrange(3)
            if kind == 0:  # one to three bits flipped
                for bit in self._rng.sample(range(8), self._rng.randint(1, 3)):
                    byte ^= 1 << bit
                out.append(byte)
                self._count(direction, "corrupted")
            elif kind == 1:
                self._count(direction, "dropped")
            else:
                out += bytes((byte, byte))
                self._count(direction, "duplicated")
        return bytes(out)

    # -- I/O ---------------------------------------------------------------
    def read(self, timeout: float) -> list[tuple[int, float]]:
        """Bytes from the host, each with its modelled arrival time; [] on timeout or while unplugged."""
        master = self._master
        if master is None:
            time.sleep(timeout)
            return []
        try:
            ready, _, _ = select.select([master], [], [], timeout)
        except (OSError, ValueError):
            return []
        if not ready:
            return []
        with self._lock:
            if self._master != master:
                return []
            try:
                data = os.read(master, 4096)
            except (BlockingIOError, OSError):
                return []
            now = time.monotonic()
            data = self._mangle(data, "rx")
            stamped = []
            # The first byte of a burst finishes arriving one byte time after it
            # was written at the earliest; the host wrote the burst at once.
            arrival = max(now, self._last_arrival + self.byte_time)
            for byte in data:
                stamped.append((byte, arrival))
                self._last_arrival = arrival
                arrival += self.byte_time
            return stamped

    def write(self, data: bytes) -> None:
        """Send to the host at the line rate (blocks for the line time)."""
        for start in range(0, len(data), 8):
            chunk = data[start : start + 8]
            delay = self._tx_free_at - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            with self._lock:
                master = self._master
                if master is None:
                    return
                self._tx_free_at = max(time.monotonic(), self._tx_free_at) + len(chunk) * self.byte_time
                chunk = self._mangle(chunk, "tx")
                try:
                    written = os.write(master, chunk)
                except BlockingIOError:
                    written = 0
                except OSError:
                    return
                self.faults.tx_overflow += len(chunk) - written
        delay = self._tx_free_at - time.monotonic()
        if delay > 0:
            time.sleep(delay)
