"""A serial-line tap, as a process of its own, between the daemon and the rig's devices: it
times the e-stop's bytes where they cross the wire, so that the rig's rendering (which can
keep its emulators waiting for the interpreter lock) does not enter the figure.

``python -m bench.wire_tap --workdir DIR --link labmate=PATH --link crsplus=PATH`` opens each
device PATH (the rig's PTY), makes a PTY of its own for it at ``DIR/<name>`` for the daemon to
open instead, and copies bytes both ways. It prints one JSON line once the links are up
(``{"links": {name: path}}``), then one JSON line per stop it sees going to a device:

- ``labmate``: each STOP request frame (``drivers.labmate.codec``);
- ``crsplus``: each Ctrl-C (0x03) that follows a byte that was not one (the first of the
  driver's three), and each ``HALT`` CR line.

Each event carries ``read`` (``time.monotonic()`` when the tap read the event's last byte from
the daemon's side: CLOCK_MONOTONIC is one clock for every process of the machine) and
``wire``: when that byte would have finished crossing a line at ``--baud`` (9600 8N1, 10 bits
a byte), every byte the daemon wrote queued behind the ones before it, as a UART sends
them. ``wire`` is the figure: a STOP frame (8 bytes) written to an idle line is on the
device 8.3 ms after the write, a Ctrl-C 1.04 ms after; one written behind an odometry
request waits for it. The tap ends when its standard input closes (its starter's pipe).
"""

from __future__ import annotations

import argparse
import json
import os
import pty
import select
import sys
import time
import tty
from pathlib import Path

from drivers.labmate import codec

CTRL_C = 0x03
BITS_PER_BYTE = 10


class Link:
    """One device line: the device's fd, the PTY the daemon opens, and the line model."""

    def __init__(self, name: str, device_path: str, workdir: Path, baud: int) -> None:
        self.name = name
        self.byte_s = BITS_PER_BYTE / baud
        self.device = os.open(device_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.device)
        self.master, self._slave = pty.openpty()  # the slave stays open: the daemon may reopen it
        tty.setraw(self._slave)
        os.set_blocking(self.master, False)
        self.path = workdir / name
        self.path.unlink(missing_ok=True)
        self.path.symlink_to(os.ttyname(self._slave))
        self.line_free_at = 0.0  # when the modelled line has sent every byte so far
        self._decoder = codec.FrameDecoder()
        self._previous = -1
        self._typed = b""

    def from_daemon(self, data: bytes, now: float) -> list[dict[str, object]]:
        """The daemon's bytes: forwarded to the device, each placed on the modelled line."""
        os.write(self.device, data)
        events: list[dict[str, object]] = []
        for byte in data:
            self.line_free_at = max(now, self.line_free_at) + self.byte_s
            what = self._stop_in(byte)
            if what:
                events.append({"link": self.name, "what": what, "read": now, "wire": self.line_free_at})
        return events

    def _stop_in(self, byte: int) -> str | None:
        if self.name == "labmate":
            frames = self._decoder.feed(bytes([byte]))
            return "stop" if any(f.command == codec.Command.STOP for f in frames) else None
        previous, self._previous = self._previous, byte
        if byte == CTRL_C:
            self._typed = b""
            return "ctrl-c" if previous != CTRL_C else None
        if byte == 0x0D:
            line, self._typed = self._typed.strip().upper(), b""
            return "halt-line" if line == b"HALT" else None
        self._typed = (self._typed + bytes([byte]))[-16:]
        return None

    def close(self) -> None:
        for fd in (self.device, self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self.path.unlink(missing_ok=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True)
    parser.add_argument("--link", action="append", required=True, help="NAME=DEVICE_PATH")
    parser.add_argument("--baud", type=int, default=codec.BAUD)
    args = parser.parse_args(argv)
    links = [Link(name, path, args.workdir, args.baud) for name, _, path in (s.partition("=") for s in args.link)]
    by_fd: dict[int, tuple[Link, bool]] = {}
    for link in links:
        by_fd[link.master] = (link, True)
        by_fd[link.device] = (link, False)
    out = sys.stdout
    out.write(json.dumps({"links": {link.name: str(link.path) for link in links}}) + "\n")
    out.flush()
    stdin = sys.stdin.fileno()
    try:
        while True:
            ready, _, _ = select.select([stdin, *by_fd], [], [])
            now = time.monotonic()
            for fd in ready:
                if fd == stdin:
                    if not os.read(stdin, 4096):
                        return 0
                    continue
                link, daemon_side = by_fd[fd]
                try:
                    data = os.read(fd, 4096)
                except (BlockingIOError, OSError):
                    continue  # the daemon has the PTY closed just now (reopening): nothing to copy
                if daemon_side:
                    for event in link.from_daemon(data, now):
                        out.write(json.dumps(event) + "\n")
                    out.flush()
                else:
                    try:
                        os.write(link.master, data)
                    except OSError:
                        pass  # nobody has the daemon's end open: the bytes are lost, as on a cable
    finally:
        for link in links:
            link.close()


if __name__ == "__main__":
    raise SystemExit(main())
