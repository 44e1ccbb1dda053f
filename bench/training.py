"""Training cost (paper 5): what it costs to collect the training sets of all five networks
from the robot's own motions and fit them, beside the paper's "approximately twenty minutes".

Run ``python -m bench.training [--quick] [--out DIR] [--data-dir STORE]``. This is the
experiment that trains the networks the other experiments share, so ``bench.report`` runs
it first: it calls ``bench.common.ensure_trained(STORE)`` (STORE default ``DIR/store``),
which trains all five from nothing on the training scene (seed 1, the rig at time scale 10,
the real drivers) unless STORE already holds networks and their cost record; then the
figures come from that record (``trained_now`` in the output says which). Quick is the
same as full: there is one training.

Measured (``bench.common.ensure_trained``'s cost record): robot time (the rig's clock) and
wall time of the whole ``Controller.train_all``; per procedure (approaching, turning —
centering and paralleling together —, reaching, adjusting), the time from its first
progress report to the next procedure's first (so the drive between two procedures counts
to the earlier one; the moments before the first sample are in no procedure); the
fitting, from the last sample to the store saved (parking the arm, fitting every network,
saving). Sample counts per network are read from the store's manifest.

Writes ``DIR/training.json``: ``{"store", "trained_now", "cost": {the record},
"networks": {name: {"samples", "steps_trained"}}, "wall_s", "unit"}``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.common import COST_FILE, FINGERPRINT, ensure_trained, has_networks
from bench.plots import pyplot

if TYPE_CHECKING:
    from bench.results import Experiment

PAPER_TRAINING_MIN = 20.0
PAPER_QUOTE = ("\"A sequence of platform motions and arm manipulations is required to train the controller. "
               "Presently, this process takes approximately twenty minutes, due largely to the bottleneck in "
               "image analysis.\" (paper 5)")
TIME_SCALE = 10.0  # bench.common.ensure_trained's default
NETWORKS = ("approaching", "centering", "paralleling", "reaching", "adjusting")


def run(store: Path, time_scale: float = TIME_SCALE) -> dict[str, Any]:
    from noviced.store import Store

    reused = has_networks(store) and (store / COST_FILE).is_file()
    started = time.monotonic()
    cost = ensure_trained(store, time_scale=time_scale)
    wall = time.monotonic() - started
    manifest = Store(store, FINGERPRINT).manifest()
    networks = {name: {"samples": entry.get("samples"), "steps_trained": entry.get("steps_trained")}
                for name, entry in manifest["networks"].items()}
    return {"bench": "training", "store": str(store), "trained_now": not reused, "cost": cost,
            "networks": networks, "wall_s": wall,
            "unit": {"wall_s": "s (wall)", "robot_s": "s of robot time (the rig's clock)",
                     "samples": "training samples in the stored set"}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.training", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="the same as full (one training either way)")
    parser.add_argument("--out", type=Path, default=Path("bench/out"))
    parser.add_argument("--data-dir", type=Path, help="the shared store (default: OUT/store)")
    parser.add_argument("--time-scale", type=float, default=TIME_SCALE,
                        help=f"robot seconds per wall second while training (default {TIME_SCALE:g})")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    store = args.data_dir or args.out / "store"
    raw = run(store, args.time_scale)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "training.json").write_text(json.dumps(raw, indent=2, default=str))
    cost = raw["cost"]
    source = "trained now" if raw["trained_now"] else f"the record of the training that filled {raw['store']}"
    print(f"training all five networks from nothing ({source}), time scale {cost.get('time_scale')}")
    print(f"{'':>12} {'robot s':>8} {'wall s':>7}")
    for name, spent in cost.get("collecting", {}).items():
        print(f"{name:>12} {spent['robot_s']:>8.0f} {spent['wall_s']:>7.0f}")
    fitting = cost.get("fitting_wall_s")
    print(f"{'fitting':>12} {'':>8} {fitting:>7.0f}" if fitting is not None else "")
    print(f"{'total':>12} {cost['robot_s']:>8.0f} {cost['wall_s']:>7.0f}   "
          f"= {cost['robot_s'] / 60:.1f} min of robot time (paper: approximately twenty minutes)")
    print("samples: " + ", ".join(f"{n} {v['samples']}" for n, v in raw["networks"].items()))
    print(f"written: {args.out / 'training.json'}")
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view (``bench.report``): robot and wall time to collect and fit all five
    networks (paper: approximately twenty minutes), per procedure, and the sample counts."""
    from bench.results import Experiment

    cost = raw["cost"]
    seed = int(cost.get("scene_seed", 1))
    exp = Experiment("training", "Training cost: collecting and fitting all five networks from nothing",
                     "5", [seed])
    exp.basis = f"1 seed ({seed}): one training run, on scene seed {seed}, so no spread"
    exp.over = f"1 training run (scene seed {seed})"
    scale = cost.get("time_scale")
    exp.add(f"collect and train all five networks, robot time at time scale {float(scale or 0):g}",
            [cost["robot_s"] / 60.0], "min", paper=PAPER_TRAINING_MIN, headline=True,
            was="collect and train all five networks, robot time")
    exp.add("collect and train all five networks, wall time", [cost["wall_s"] / 60.0], "min")
    collecting = cost.get("collecting", {})
    for name, spent in collecting.items():
        exp.add(f"collecting for {name}, robot time", [spent["robot_s"]], "s")
        exp.add(f"collecting for {name}, wall time", [spent["wall_s"]], "s")
    fitting = cost.get("fitting_wall_s")
    exp.add("fitting every network and saving (after the last sample), wall time", [fitting], "s")
    if fitting is not None and scale:
        exp.add("fitting every network and saving, robot time", [fitting * float(scale)], "s",
                note="the rig's clock runs on during the fitting: its wall time times the time scale")
    unattributed = cost["robot_s"] - sum(s["robot_s"] for s in collecting.values()) - (
        (fitting or 0.0) * float(scale or 0.0))
    exp.add("before the first sample (in no procedure), robot time", [max(0.0, unattributed)], "s")
    networks = raw.get("networks", {})
    for name in NETWORKS:
        entry = networks.get(name)
        exp.add(f"{name} training samples", [entry.get("samples") if entry else None], "samples",
                note="" if entry else "not in the store")
    exp.add("training samples, all five networks", [sum(int(networks[n]["samples"] or 0) for n in NETWORKS
                                                        if n in networks)], "samples")
    reports = cost.get("reports") or []
    if reports:
        motions = sum(int(r.get("motions", 0)) for r in reports)
        wasted = sum(sum(r.get("rejected", {}).values()) for r in reports)
        exp.add("motions, all procedures (platform and arm)", [motions], "motions")
        exp.add("motions that gave no sample, share of all motions", [100.0 * wasted / motions if motions else None],
                "%", headline=True, better="lower")
        for r in reports:
            for why, count in sorted(r.get("rejected", {}).items()):
                exp.add(f"{r['procedure']}: motions without a sample: {why}", [count], "motions")
            for why, count in sorted(r.get("skipped", {}).items()):
                exp.add(f"{r['procedure']}: candidates not moved to: {why}", [count], "candidates")
        exp.notes.append("A motion counts once it is sent; it gives no sample when its look (or its path) does not "
                         "yield one, for the reason named. A candidate not moved to costs no motion: outside the "
                         "arm's joint limits, or predicted unseen from the sweep's own looks so far "
                         "(noviced.training.VisibilityMemory).")
    exp.notes.append(PAPER_QUOTE + " The paper's twenty minutes are the real robot's time, so the comparison "
                     f"is with the rig's robot time (its clock runs at {scale}x wall time here).")
    exp.notes.append("Trained now by bench.common.ensure_trained on scene seed "
                     f"{seed} (rig, real drivers)." if raw.get("trained_now") else
                     f"The store {raw.get('store')} already held networks and their cost record: "
                     "these figures are that record's, from the run that trained them (nothing was trained now).")
    exp.notes.append("A procedure's time runs from its first progress report to the next procedure's first, so "
                     "driving between procedures counts to the earlier one; turning trains centering and "
                     "paralleling together (one set each from the same turns).")
    exp.notes.append(f"The rig's clock runs at {scale}x wall time whatever the host computes (held only while the "
                     "contact physics catches up), so each wall second of "
                     f"computing (vision, fitting) counts as {scale} s of robot time here: the fitting's robot time "
                     "is that of a host this much slower than this one, not a property of the robot.")
    exp.plots.append(_plot(cost, out_dir))
    return exp


def _plot(cost: dict[str, Any], out_dir: Path) -> str:
    plt = pyplot()

    collecting = cost.get("collecting", {})
    scale = float(cost.get("time_scale") or 0.0)
    names = list(collecting) + ["fitting"]
    robot_min = [collecting[n]["robot_s"] / 60.0 for n in collecting] + [
        (cost.get("fitting_wall_s") or 0.0) * scale / 60.0]
    wall_min = [collecting[n]["wall_s"] / 60.0 for n in collecting] + [(cost.get("fitting_wall_s") or 0.0) / 60.0]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), gridspec_kw={"wspace": 0.9})
    left, right = axes
    bottom = 0.0
    for name, value in zip(names, robot_min):
        left.bar(["NOVICE (rig)"], [value], bottom=bottom, label=name)
        bottom += value
    left.bar(["paper"], [PAPER_TRAINING_MIN], color="0.6")
    left.set_ylabel("robot time (min)")
    left.set_title("Training all five networks")
    left.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    right.barh(names, wall_min, color="tab:blue")
    right.set_xlabel("wall time (min)")
    right.set_title(f"Wall time (rig at {scale:g}x)")
    right.invert_yaxis()
    name = "training.png"
    fig.savefig(out_dir / name, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return name
