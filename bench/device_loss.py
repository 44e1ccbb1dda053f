"""How soon ``noviced`` notices a device lost during a job that does not use it: the arm
unplugged while a ``move`` job drives the platform, the platform unplugged while a ``joints``
job swings the arm (issue 15: within 1 s, and the job stops).

Run ``python -m bench.device_loss [--trials N]``. One ``noviced --sim`` at time scale 1 (the
daemon's probing runs on wall seconds, so robot and wall time agree), on the standard scene.
Each trial starts the job, waits ``SETTLE_S`` (the lost device's line has been quiet that long,
the worst case for noticing it), unplugs the other device through the rig's control
interface, and reads:

- ``noticed_s``: from the unplug request's wall time to the daemon's own wall time of marking
  the device down (``status.devices.<name>.since``; one host, one clock);
- the job's outcome (it must fail, ``device_down``, naming the device);
- ``moved_after_mm`` / ``swung_after_deg``: how far the device the job used moved between the
  unplug and the end of the trial (by rig truth), against what the whole job would have moved.

The device is plugged back in and the daemon waits for it before the next trial. Writes
``device_loss.json`` (in ``--out``, default ``bench/out``; ``bench.report`` reads it with
``summarize``); prints the median and the maximum of ``noticed_s`` for each case. Nothing
is asserted (tests/test_daemon.py runs one trial of each and asserts it).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import harness
from harness.daemon import wait_for_device

if TYPE_CHECKING:
    from bench.results import Experiment

log = logging.getLogger("bench.device_loss")

OUT = Path(__file__).parent / "out"
SETTLE_S = 1.0
ROBOT = "losstest"
# (the device unplugged, the rig's name for its line, the job that leaves it alone).
CASES = (("arm", "crsplus", "move", {"mm": -2500}), ("base", "labmate", "joints", {"deg": [-150, 90, 0, 0, 0]}))


def _posture(truth: dict[str, Any], device: str) -> list[float]:
    if device == "move":
        pose = truth["platform"]["pose"]
        return [pose["x_mm"], pose["y_mm"]]
    return list(truth["arm"]["link_deg"])


def trial(daemon: harness.DaemonProcess, lost: str, line: str, verb: str, args: dict[str, Any]) -> dict[str, Any]:
    """One job, the other device unplugged ``SETTLE_S`` into it, then plugged back in."""
    client = daemon.client()
    rig = daemon.rig()
    outcome: dict[str, Any] = {}
    worker = threading.Thread(target=lambda: outcome.update(client.call(verb, args, timeout=120)))
    before = _posture(rig.truth(), verb)
    worker.start()
    try:
        time.sleep(SETTLE_S)
        unplugged = time.time()
        at_unplug = _posture(rig.truth(), verb)
        rig.post("/fault/unplug", device=line)
        worker.join(120)
        status = wait_for_device(client, lost, "down", 10)
        after = _posture(rig.truth(), verb)
    finally:
        worker.join(120)
        rig.post("/fault/replug", device=line)
    wait_for_device(client, lost, "up", 60)
    # Back to where the trial began, for the next one.
    if verb == "move":
        back = client.call("move", {"mm": math.dist(before, _posture(rig.truth(), verb))}, timeout=120)
    else:
        back = client.call("joints", {"deg": [0, 90, 0, 0, 0]}, timeout=120)
    if not back.get("ok"):
        raise harness.HarnessError(f"returning after the trial: {back}")
    error = outcome.get("error") or {}
    row = {"lost": lost, "job": verb, "noticed_s": status["devices"][lost]["since"] - unplugged,
           "job_ok": outcome.get("ok"), "code": error.get("code"), "message": error.get("message"),
           "held": status.get("held")}
    if verb == "move":
        row["moved_after_mm"] = math.dist(at_unplug, after)
        row["moved_before_mm"] = math.dist(before, at_unplug)
    else:
        row["swung_after_deg"] = max(abs(a - b) for a, b in zip(at_unplug, after))
        row["swung_before_deg"] = max(abs(a - b) for a, b in zip(before, at_unplug))
    return row


def sim_daemon(workdir: Path) -> harness.DaemonProcess:
    """``noviced --sim`` at time scale 1 on the standard scene."""
    return harness.DaemonProcess(workdir, robot=ROBOT, config_text="[sim]\ntime_scale = 1.0\n")


def run(trials: int) -> dict[str, Any]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-device-loss-") as tmp:
        daemon = sim_daemon(Path(tmp))
        try:
            daemon.wait_ready()
            for k in range(trials):
                for lost, line, verb, args in CASES:
                    row = trial(daemon, lost, line, verb, args)
                    log.info("trial %d: %s", k, row)
                    rows.append(row)
        finally:
            daemon.close()
    summary = {}
    for lost, _, verb, _ in CASES:
        noticed = [r["noticed_s"] for r in rows if r["lost"] == lost]
        summary[f"{lost} lost during {verb}"] = {
            "trials": len(noticed), "noticed_median_s": statistics.median(noticed), "noticed_max_s": max(noticed),
            "jobs_stopped_device_down": sum(1 for r in rows if r["lost"] == lost and r["code"] == "device_down")}
    return {"settle_s": SETTLE_S, "summary": summary, "rows": rows}


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view (``bench.report``): how soon each loss was noticed, and the jobs stopped."""
    from bench.results import Experiment

    exp = Experiment("device_loss", "A device lost during a job that leaves it alone", "— (no daemon in the paper)", [])
    trials = max(figures["trials"] for figures in raw["summary"].values())
    exp.basis = (f"no seed (one daemon at time scale 1): {trials} trials of each case, unplugged "
                 f"{raw['settle_s']:g} s into the job")
    exp.over = f"1 run (no seed): {trials} trials"
    for case, figures in raw["summary"].items():
        exp.add(f"{case}: noticed after, median", [figures["noticed_median_s"]], "s", headline=case.startswith("arm"))
        exp.add(f"{case}: noticed after, max", [figures["noticed_max_s"]], "s")
        exp.add(f"{case}: jobs stopped device_down", [figures["jobs_stopped_device_down"]], "jobs", better="higher")
    exp.notes.append("Target (issue 15): noticed within 1 s, the job stopped.")
    return exp


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=10, help="trials of each case (default 10)")
    parser.add_argument("--quick", action="store_true", help="3 trials of each case")
    parser.add_argument("--out", type=Path, default=OUT, help="where device_loss.json goes (default bench/out)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    result = run(3 if args.quick else args.trials)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "device_loss.json").write_text(json.dumps(result, indent=2) + "\n")
    for case, figures in result["summary"].items():
        sys.stdout.write(f"{case}: noticed after {figures['noticed_median_s']:.2f} s median, "
                         f"{figures['noticed_max_s']:.2f} s max ({figures['trials']} trials; "
                         f"{figures['jobs_stopped_device_down']} jobs stopped device_down)\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
