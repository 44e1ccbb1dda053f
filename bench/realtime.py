"""Robot time like for like with a robot: all five networks trained from nothing, then docks
without navigation, the rig's clock at time scale 1 (robot seconds are wall seconds).

Run ``python -m bench.realtime [--quick] [--out DIR]``. Figures are measured and printed,
nothing is asserted. ``DIR/realtime.json`` holds the raw measurements.

Why time scale 1
----------------
The other experiments run the rig's clock 10 times faster than the wall clock, for speed.
What the robot does physically (accelerations, speeds, the arm's motions, the cameras' frame
clock) then takes a tenth of the wall time; what takes wall time does not shrink: the serial
lines' bytes at 9600 baud ("bytes on a wire take the time they take", ``simrig.clock``), the
drivers' status polls, the host's computing (vision, fitting). At time scale 10 each wall
second of those counts as 10 s of robot time. A 60 mm approaching step, measured: 2.4 s of
robot time at time scale 10 and 0.8 s at time scale 1 (the platform's own motion profile is
0.69 s; the look after it 0.6 s and 0.1 s). On a robot the two clocks are one, so these
robot-time figures are the ones to set beside the paper's real seconds; the time-scale-10
figures of ``bench.training`` and ``bench.task`` are those of a host ten times slower.

How it is measured
------------------
* Training: ``bench.common.ensure_trained`` into this run's own empty store (never the shared
  one), time scale 1, the training scene (seed 1), the real drivers: ``Controller.train_all``
  with the default plan (63 reaching samples, 20 adjusting perturbations, 12 turning
  rotations, 40 approaching views). Robot time is the rig's clock across it.
* Docks: ``bench.task.run`` on that store at time scale 1: the near-side scenes of
  ``tests/test_controller_hil.py`` (``bench.task.NEAR_SIDE_SEEDS``; quick: the first three),
  docked in turn by one controller with online learning on; success is ``DockResult.ok`` and
  the rig's truth ``held_and_lifted``; robot time per operation as ``bench.task`` records it.
* It runs alone (``bench.report``'s ``alone``): at time scale 1 the host's load is the robot's
  time.

Writes ``DIR/realtime.json``: ``{"bench": "realtime", "time_scale": 1.0, "quick",
"training": bench.training.run's record, "task": bench.task.run's record, "wall_s"}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench import task, training

if TYPE_CHECKING:
    from bench.results import Experiment

KEY = "realtime"
TIME_SCALE = 1.0
QUICK_SEEDS = task.NEAR_SIDE_SEEDS[:3]


def run(quick: bool) -> dict[str, Any]:
    started = time.monotonic()
    seeds = list(QUICK_SEEDS if quick else task.NEAR_SIDE_SEEDS)
    workdir = Path(tempfile.mkdtemp(prefix="bench-realtime-"))
    try:
        store = workdir / "store"
        trained = training.run(store, TIME_SCALE)
        docked = task.run(seeds, store, quick, TIME_SCALE)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return {"bench": KEY, "time_scale": TIME_SCALE, "quick": quick, "training": trained, "task": docked,
            "wall_s": time.monotonic() - started}


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view: training's and the near-side docks' robot time at time scale 1,
    beside the paper's twenty minutes and 30-90 s."""
    from bench.results import Experiment, seeds_text

    cost = raw["training"]["cost"]
    docks = raw["task"]["docks"]
    seeds = [int(d["seed"]) for d in docks]
    exp = Experiment(KEY, "Robot time like for like: training and docking with the rig's clock at time scale 1",
                     "5; 6", seeds)
    exp.basis = (f"{seeds_text(seeds, 'scene')} docked once each without navigation, after 1 training from "
                 f"nothing (scene seed {cost.get('scene_seed', 1)}); spread over the scenes")
    exp.over = f"1 training, {len(docks)} scenes x 1 dock"
    exp.add("train all five networks from nothing, robot time at time scale 1", [cost["robot_s"] / 60.0], "min",
            paper=training.PAPER_TRAINING_MIN, headline=True, seeds=[int(cost.get("scene_seed", 1))],
            over="1 training run")
    for name, spent in cost.get("collecting", {}).items():
        exp.add(f"collecting for {name}, robot time at time scale 1", [spent["robot_s"]], "s",
                seeds=[int(cost.get("scene_seed", 1))])
    reports = cost.get("reports") or []
    motions = sum(int(r.get("motions", 0)) for r in reports)
    wasted = sum(sum(r.get("rejected", {}).values()) for r in reports)
    if motions:
        exp.add("training motions that gave no sample, share of all motions", [100.0 * wasted / motions], "%",
                better="lower", seeds=[int(cost.get("scene_seed", 1))], note=f"{wasted} of {motions} motions")
    near = [d for d in docks if not d["navigated"]]
    exp.add("grasped and held (rig truth), near-side scenes", [1.0 if d["ok"] and d["held"] else 0.0 for d in docks],
            "fraction", headline=True)
    exp.add("dock and grasp without navigation, robot time at time scale 1, median",
            [statistics.median(d["robot_s"] for d in near)] if near else [], "s",
            paper=sum(task.PAPER_NEAR_S) / 2, headline=True, seeds=[int(d["seed"]) for d in near],
            note="paper: \"in the order of 30 to 90 seconds\" (60 s is that range's middle); the median over "
                 f"{len(near)} docks", over=f"{len(near)} scenes, 1 dock each")
    exp.add("dock and grasp without navigation, robot time at time scale 1", [d["robot_s"] for d in near], "s",
            seeds=[int(d["seed"]) for d in near])
    for name in sorted({n for d in near for n in d.get("robot_s_by_operation", {})}):
        exp.add(f"robot time in {name}, per dock without navigation, at time scale 1",
                [d.get("robot_s_by_operation", {}).get(name, 0.0) for d in near], "s",
                seeds=[int(d["seed"]) for d in near])
    failed = [f"seed {d['seed']}: {d['reason']}" + ("" if d["held"] else " (not held by rig truth)")
              for d in docks if not (d["ok"] and d["held"])]
    if failed:
        exp.notes.append("Failed: " + "; ".join(failed) + ".")
    navigated = [d["seed"] for d in docks if d["navigated"]]
    if navigated:
        exp.notes.append(f"Navigated (not counted in the rows without navigation): seeds {navigated}.")
    exp.notes.append("At time scale 10 (bench.training, bench.task) the serial lines' bytes, the drivers' polls and "
                     "the host's computing count ten times over in robot time; here the rig's clock is the wall "
                     "clock, as a robot's is. The training and the docks are this run's own, on this 2-core host, "
                     "with nothing else running (bench.report runs it alone).")
    exp.notes.append(training.PAPER_QUOTE + " " + task.PAPER_QUOTE)
    return exp


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.realtime", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help=f"dock seeds {list(QUICK_SEEDS)} only (full: "
                        f"{list(task.NEAR_SIDE_SEEDS)})")
    parser.add_argument("--out", type=Path, default=Path("bench/out"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    raw = run(args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{KEY}.json").write_text(json.dumps(raw, indent=2, default=str))
    cost = raw["training"]["cost"]
    sys.stdout.write(f"time scale {TIME_SCALE:g}: training all five networks {cost['robot_s'] / 60.0:.1f} min of "
                     "robot time (paper: about 20)\n")
    for d in raw["task"]["docks"]:
        sys.stdout.write(f"  seed {d['seed']}: {'grasped' if d['ok'] and d['held'] else 'FAILED ' + d['reason']}, "
                         f"{d['robot_s']:.1f} s robot{', navigated' if d['navigated'] else ''}\n")
    near = [d["robot_s"] for d in raw["task"]["docks"] if not d["navigated"]]
    if near:
        sys.stdout.write(f"docks without navigation: median {statistics.median(near):.1f} s of robot time "
                         "(paper: 30-90 s)\n")
    sys.stdout.write(f"wall time {raw['wall_s']:.0f} s; written: {args.out / (KEY + '.json')}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
