"""The e-stop bench's line tap (``bench.wire_tap``), a process of its own: it copies bytes both
ways between its PTY and the device's, and times each stop by a 9600-baud line model, a
byte's end queued behind the bytes written before it."""

from __future__ import annotations

import json
import os
import pty
import subprocess
import sys
import time
import tty
from pathlib import Path

from drivers.labmate import codec

BYTE_S = 10 / 9600


def _read(fd: int, size: int, timeout_s: float = 5.0) -> bytes:
    got = b""
    deadline = time.monotonic() + timeout_s
    while len(got) < size and time.monotonic() < deadline:
        try:
            got += os.read(fd, size - len(got))
        except BlockingIOError:
            time.sleep(0.005)
    return got


def test_the_tap_copies_both_ways_and_times_stops_on_a_9600_baud_line(tmp_path: Path) -> None:
    device_master, device_slave = pty.openpty()  # the "device": the tap opens its slave end
    tty.setraw(device_master)
    os.set_blocking(device_master, False)
    links = {}
    tap = subprocess.Popen([sys.executable, "-m", "bench.wire_tap", "--workdir", str(tmp_path),
                            "--link", f"labmate={os.ttyname(device_slave)}"],
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    host = None
    try:
        assert tap.stdout is not None
        links = json.loads(tap.stdout.readline())["links"]
        host = os.open(links["labmate"], os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(host)
        move = codec.encode_request(1, codec.Move(100, 100))  # 14 bytes
        stop = codec.encode_request(2, codec.Stop())  # 8 bytes
        written = time.monotonic()
        os.write(host, move + stop)
        assert _read(device_master, len(move) + len(stop)) == move + stop  # to the device, unchanged
        os.write(device_master, b"reply")
        assert _read(host, 5) == b"reply"  # and back
        event = json.loads(tap.stdout.readline())
        assert event["link"] == "labmate" and event["what"] == "stop"
        assert written <= event["read"] < event["wire"]
        # Queued behind the MOVE on the modelled line: 22 byte times after the read, at least.
        assert event["wire"] - event["read"] >= (len(move) + len(stop)) * BYTE_S - 1e-6
    finally:
        assert tap.stdin is not None
        tap.stdin.close()  # the tap ends when its starter's pipe closes
        assert tap.wait(10) == 0
        for fd in (host, device_master, device_slave):
            if fd is not None:
                os.close(fd)
    assert not Path(links.get("labmate", tmp_path / "labmate")).exists()  # its PTY link removed
