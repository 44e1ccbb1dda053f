"""``make bench``: run every benchmark in ``bench/`` in turn and print its figures.

Each benchmark is a module run as ``python -m NAME`` in its own process (so one
that crashes or leaks cannot skew the next); they measure, they assert nothing. The experiments and the report of the experiments issue will extend
this runner.

Each runs with its defaults (no ``--quick``): ``bench.reaching`` (first-attempt reaching
error on the rig at 8/22/63/143 samples, 3 seeds, JSON in ``bench/out/reaching.json``) takes
about 12 minutes on a 2-core machine; ``python -m bench.reaching --quick`` (1 seed, ~4 min)
is the short form. ``bench.adaptation`` (cameras knocked after training, three scenes docked
four times each, JSON in ``bench/out/adaptation.json``) takes about 6 minutes; ``--quick``
(one scene, three sequences) about 4. ``bench.daemon`` (a real ``noviced --sim``: state topic
rates and jitter, e-stop latency to the emulators' wire, control-loop lateness and CPU/RSS
idle, training and moving; JSON in ``bench/out/daemon.json``) takes about 4 minutes;
``--quick`` about 2.5.
"""

from __future__ import annotations

import subprocess
import sys
import time

BENCHES = ("bench.render", "bench.camera_fps", "bench.labmate_rtt", "bench.crsplus_rtt", "bench.vision", "bench.nets",
           "bench.reaching", "bench.adaptation", "bench.daemon")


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
