"""CRS Plus bench: round-trip times of the real driver over the rig's emulated 9600 baud line.

Run ``python -m bench.crsplus_rtt`` (or ``python bench/crsplus_rtt.py``). It builds
a PtyLink, an ArmModel and the CrsPlusEmulator in a temporary directory, opens the
CRS Plus driver on the PTY symlink through the backend registry (a ``crsplus`` section)
and times, call by call through the driver's
public API: ``commanded()`` (W0), ``status()`` (STATUS), ``set_speed(50)``
(SPEED 50) and ``move_joint(1, +-0.5)`` (JOINT 1,0.5, which the Arm interface
precedes with a W0 read to check the limits). Each median and 90th percentile
is set against the line-time floor of the call: every byte that crossed the
wire in either direction (characters typed, their echoes, the reply and the
prompt, counted by the driver) x 10 bits / 9600 baud. Typing is paced on the
echo, so for the typed part the floor already includes the echo round trip.
The sim clock runs 200 times faster than wall time, so the 0.5 deg move and
its settling take about half a millisecond and the JOINT row is line time too.
A second table repeats the calls with 1 % of bytes corrupted and 1 % dropped
in both directions. Figures are printed; nothing is asserted.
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
from drivers.interfaces import Arm
from simrig.clock import SimClock
from simrig.crsplus_emu import CrsPlusEmulator
from simrig.models import ArmModel
from simrig.pty_link import PtyLink

log = logging.getLogger(__name__)

BAUD = 9600
BITS_PER_BYTE = 10  # 8N1


def percentile(samples: list[float], fraction: float) -> float:
    ordered = sorted(samples)
    return ordered[min(len(ordered) - 1, int(round(fraction * (len(ordered) - 1))))]


def wire_bytes(arm: Arm) -> tuple[int, int]:
    """(bytes written, bytes read) so far: the serial driver counts them (``wire_bytes``)."""
    counted = getattr(arm, "wire_bytes", None)
    if counted is None:
        raise TypeError(f"{type(arm).__name__} does not count its wire bytes: this bench needs the crsplus driver")
    return counted


def measure(arm: Arm, call: Callable[[], object], count: int) -> tuple[list[float], float]:
    """Wall time of each call, and the median number of bytes on the wire per call."""
    times, wire = [], []
    for _ in range(count):
        sent, received = wire_bytes(arm)
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
        after_sent, after_received = wire_bytes(arm)
        wire.append(after_sent - sent + after_received - received)
    return times, statistics.median(wire)


def operations(arm: Arm) -> list[tuple[str, Callable[[], object]]]:
    direction = [1.0]

    def joint() -> None:
        arm.move_joint(1, 0.5 * direction[0])
        direction[0] = -direction[0]

    return [
        ("W0", arm.commanded),
        ("STATUS", arm.status),
        ("SPEED 50", lambda: arm.set_speed(50)),
        ("JOINT 1,0.5 (+W0)", joint),
    ]


def table(title: str, rows: list[tuple[str, list[float], float]], floor_bytes: list[float] | None = None) -> None:
    """``floor_bytes``: bytes of the clean exchange, when ``rows`` were measured on a noisy line."""
    print(f"\n{title}")
    print(f"{'call':<20}{'median ms':>11}{'p90 ms':>9}{'bytes':>8}{'floor ms':>10}{'ratio':>8}")
    for index, (name, samples, wire) in enumerate(rows):
        floor = (floor_bytes[index] if floor_bytes else wire) * BITS_PER_BYTE / BAUD
        median = statistics.median(samples)
        print(
            f"{name:<20}{median * 1e3:>11.1f}{percentile(samples, 0.9) * 1e3:>9.1f}"
            f"{wire:>8.0f}{floor * 1e3:>10.1f}{median / floor:>8.2f}"
        )


def run(samples: int, noisy_samples: int) -> None:
    with tempfile.TemporaryDirectory(prefix="crsplus-bench-") as workdir:
        link = PtyLink(os.path.join(workdir, "crsplus"), BAUD, seed=1)
        clock = SimClock(time_scale=200.0)
        model = ArmModel(clock, seed=1)
        emulator = CrsPlusEmulator(link, model, clock)
        emulator.start()
        try:
            started = time.perf_counter()
            arm = registry.open_arm({"interface": "crsplus", "port": link.link_path})
            opened = time.perf_counter() - started
            try:
                arm.move_to([0.0, 60.0, 30.0, 0.0, 0.0])
                rows = []
                for name, call in operations(arm):
                    times, wire = measure(arm, call, samples)
                    rows.append((name, times, wire))
                table(f"CRS Plus over a clean 9600 baud line ({samples} calls each; open + handshake "
                      f"{opened * 1e3:.0f} ms)", rows)
                clean_bytes = [wire for _, _, wire in rows]
                print(f"receiver overruns: {emulator.chars_dropped_overrun} (echo pacing never outruns the controller)")
                if noisy_samples:
                    link.set_faults(corrupt=0.01, drop=0.01, direction="both")
                    before = arm.link_stats()
                    rows = []
                    for name, call in operations(arm):
                        times, wire = measure(arm, call, noisy_samples)
                        rows.append((name, times, wire))
                    link.set_faults(0.0, 0.0)
                    table(f"Same calls, 1 % of bytes corrupted + 1 % dropped both ways ({noisy_samples} calls each; "
                          f"bytes: median on the wire incl. retries; floor: the clean exchange)", rows,
                          floor_bytes=clean_bytes)
                    after = arm.link_stats()
                    print(
                        f"recoveries: {after.echo_errors - before.echo_errors} echo errors, "
                        f"{after.retransmits - before.retransmits} retransmits, "
                        f"{after.crc_errors - before.crc_errors} rejected replies, "
                        f"{after.timeouts - before.timeouts} timeouts, "
                        f"{after.duplicates - before.duplicates} motions found done after a lost reply; "
                        f"link injected {link.faults}"
                    )
            finally:
                arm.close()
        finally:
            emulator.close()
            link.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=40, help="calls per operation on the clean line")
    parser.add_argument("--noisy-samples", type=int, default=15, help="calls per operation on the noisy line (0: skip)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    run(args.samples, args.noisy_samples)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
