"""``make bench-speed``: run the speed benchmarks in ``bench/`` in turn and print their figures
(``make bench`` is the experiments and their report: ``bench.report``).

Each benchmark is a module run as ``python -m NAME`` in its own process (so one that crashes
or leaks cannot skew the next); they measure, they assert nothing. ``bench.render``,
``bench.camera_fps``, ``bench.labmate_rtt``, ``bench.crsplus_rtt``, ``bench.vision`` and
``bench.nets`` take seconds to a minute each; ``bench.zenoh_rtt`` (the bus's command round trip
and publish rate) about a minute; ``bench.daemon`` (a real ``noviced --sim``: state topic rates
and jitter, command round trips, e-stop latency to the emulators' wire, control-loop lateness,
CPU and RSS idle, training and moving; JSON in ``bench/out/daemon.json``) about 4 minutes,
``--quick`` about 2.5; ``bench.view_cost`` (the live view and the recording: the daemon's CPU,
loop lateness p99 and e-stop latency with both off and on, alternating; JSON in
``bench/out/view_cost.json``) about 5 minutes; ``bench.device_loss`` (how soon a device lost
during a job that leaves it alone is noticed, 10 trials of each; JSON in
``bench/out/device_loss.json``) about 2 minutes; ``bench.estop`` (the e-stop to the wire, tap-timed,
in six states, 200 stops each; ``bench/out/estop.json``) about 25 minutes; ``bench.fleet`` (20 robots on the virtual
backend behind one router: round trips through one and two routers, state fan-in;
``bench/out/fleet.json``) about a minute. The rig experiments (``bench.reaching``, ``bench.adaptation``, ...) run
under ``bench.report``.
"""

from __future__ import annotations

import subprocess
import sys
import time

BENCHES = ("bench.render", "bench.camera_fps", "bench.labmate_rtt", "bench.crsplus_rtt", "bench.vision", "bench.nets",
           "bench.zenoh_rtt", "bench.daemon", "bench.view_cost", "bench.device_loss", "bench.estop", "bench.fleet")


def main(argv: list[str] | None = None) -> int:
    names = (argv if argv is not None else sys.argv[1:]) or list(BENCHES)
    failed = []
    for name in names:
        sys.stdout.write(f"\n=== {name} ===\n")
        sys.stdout.flush()
        started = time.monotonic()
        code = subprocess.run([sys.executable, "-m", name], check=False).returncode
        if code:
            failed.append(name)
        sys.stdout.write(f"({name}: {time.monotonic() - started:.0f} s)\n")
    if failed:
        sys.stdout.write(f"\nfailed: {', '.join(failed)}\n")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
