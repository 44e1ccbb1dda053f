"""Labmate bench: round-trip times of the real driver over the rig's emulated 9600 baud line.

Run ``python -m bench.labmate_rtt`` (or ``python bench/labmate_rtt.py``). It builds
a PtyLink, a BaseModel and the LabmateEmulator in a temporary directory, opens the
Labmate driver on the PTY symlink through the backend registry (a ``labmate`` section),
and times GET_STATUS, GET_ODOMETRY and
MOVE 0 (a motion command that moves nothing) call by call from the driver's
public API. Each median and 90th percentile is set against the line-time floor
of the exchange, (request bytes + reply bytes) x 10 bits / 9600 baud, which no
implementation can beat. A second table repeats the calls with 1 % of bytes
corrupted and 1 % dropped in both directions, to show what retransmission
costs (measured by a second driver, opened from a section with a shorter
``reply_timeout_s``). Figures are printed; nothing is asserted.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from drivers import registry
from drivers.interfaces import MobileBase
from drivers.labmate import codec
from simrig.clock import SimClock
from simrig.labmate_emu import LabmateEmulator
from simrig.models import BaseModel
from simrig.pty_link import PtyLink

log = logging.getLogger(__name__)


def exchange_bytes(request: codec.Message, reply: codec.Message) -> tuple[int, int]:
    return codec.frame_size(len(request.encode())), codec.frame_size(len(reply.encode()))


EXCHANGES: list[tuple[str, codec.Message, codec.Message]] = [
    ("GET_STATUS", codec.GetStatus(), codec.StatusReply(0, 0, 0, 0, 0)),
    ("GET_ODOMETRY", codec.GetOdometry(), codec.OdometryReply(0, 0, 0, 0)),
    ("MOVE 0", codec.Move(0, 200), codec.MotionReply(0)),
]


def percentile(samples: list[float], fraction: float) -> float:
    ordered = sorted(samples)
    return ordered[min(len(ordered) - 1, int(round(fraction * (len(ordered) - 1))))]


def time_calls(call: Callable[[], object], count: int) -> list[float]:
    samples = []
    for _ in range(count):
        start = time.perf_counter()
        call()
        samples.append(time.perf_counter() - start)
    return samples


SECTION = {"interface": "labmate", "max_retries": 30}
LOSSY_REPLY_TIMEOUT_S = 0.03


def calls_of(base: MobileBase) -> dict[str, Callable[[], object]]:
    return {"GET_STATUS": base.status, "GET_ODOMETRY": base.odometry,
            "MOVE 0": lambda: base.move(0.0, wait=False)}


def print_stats(base: MobileBase) -> None:
    stats = base.link_stats()
    print(f"\nlink_stats: sent {stats.frames_sent}, received {stats.frames_received}, "
          f"retransmits {stats.retransmits}, rtt mean {stats.rtt_mean_s * 1000:.1f} ms, "
          f"max {stats.rtt_max_s * 1000:.1f} ms (first attempts only)")


def run(count: int, lossy_count: int, time_scale: float) -> None:
    with tempfile.TemporaryDirectory(prefix="labmate-bench-") as directory:
        link = PtyLink(os.path.join(directory, "labmate"), 9600, seed=3)
        clock = SimClock(time_scale)
        base_model = BaseModel(clock)
        emulator = LabmateEmulator(link, base_model, clock)
        emulator.start()
        try:
            opened = time.perf_counter()
            with registry.open_base({**SECTION, "port": link.link_path}) as base:
                open_s = time.perf_counter() - opened
                print(f"Labmate round trips over the emulated 9600 8N1 line (time scale {time_scale:g}, "
                      f"{count} calls each; open + handshake {open_s * 1000:.1f} ms)")
                report(calls_of(base), count)
                print("(PtyLink hands the host each 8-byte chunk as it starts on the wire, then holds the\n"
                      " emulator until the line is free: back-to-back exchanges run at the line rate, and a\n"
                      " ratio of ~1.0 means the driver and emulator add nothing measurable to the line time.)")
                print_stats(base)
            if lossy_count:
                lossy_section = {**SECTION, "port": link.link_path, "reply_timeout_s": LOSSY_REPLY_TIMEOUT_S}
                with registry.open_base(lossy_section) as base:
                    link.set_faults(corrupt=0.01, drop=0.01, direction="both")
                    before = base.link_stats()
                    print(f"\nSame calls with 1 % corrupt + 1 % drop both ways ({lossy_count} calls each, "
                          f"reply_timeout_s {LOSSY_REPLY_TIMEOUT_S}, max_retries {SECTION['max_retries']})")
                    report(calls_of(base), lossy_count)
                    after = base.link_stats()
                    link.set_faults()
                    calls_made = 3 * lossy_count
                    print(f"retransmits per call {(after.retransmits - before.retransmits) / calls_made:.2f}, "
                          f"timeouts {after.timeouts - before.timeouts}, "
                          f"corrupt replies {after.crc_errors - before.crc_errors}, "
                          f"device duplicates suppressed {emulator.counters().duplicates_suppressed}")
                    print_stats(base)
        finally:
            emulator.close()
            link.close()


def report(calls: dict[str, Callable[[], object]], count: int) -> None:
    print(f"{'exchange':<13} {'req B':>5} {'rep B':>5} {'floor ms':>9} {'median ms':>10} {'p90 ms':>8} "
          f"{'median/floor':>13}")
    for name, request, reply in EXCHANGES:
        request_bytes, reply_bytes = exchange_bytes(request, reply)
        floor = codec.line_time_s(request_bytes + reply_bytes)
        samples = time_calls(calls[name], count)
        median = statistics.median(samples)
        print(f"{name:<13} {request_bytes:>5} {reply_bytes:>5} {floor * 1000:>9.1f} {median * 1000:>10.1f} "
              f"{percentile(samples, 0.9) * 1000:>8.1f} {median / floor:>13.2f}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=200, help="calls per exchange on the clean line")
    parser.add_argument("--lossy-count", type=int, default=100, help="calls per exchange on the lossy line (0: skip)")
    parser.add_argument("--time-scale", type=float, default=20.0, help="sim time scale (does not scale the line)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    run(args.count, args.lossy_count, args.time_scale)


if __name__ == "__main__":
    main()
