"""Adaptation bench (paper 7, Figure 12's set-up): knock the cameras after training and count
how many docking sequences the robot needs before it docks with no corrective adjusting.

Run ``python -m bench.adaptation [--quick] [--sequences N] [--scenes SEEDS] [--data-dir DIR]``.
One rig (time scale 10) and the real drivers; the controller trains all five networks
from nothing (or loads them from ``--data-dir``, which it then never writes), then for
each scene: the left camera is turned 4 degrees about its y axis and the right 4 degrees
about its x axis (the issue's perturbation; the paper turned one camera), online training
on, and the same scene is docked ``N`` times in a row. Per sequence: grasped (rig truth),
first-attempt reaching error (px, vision), adjusting steps, reach attempts, corrective
rotations, re-learning sweeps, wall and robot time, arm collisions (rig truth; a stop latched
between docks is acknowledged before the next). The paper: no corrective rotation or
adjusting after three sequences; the issue's target: one.

Writes ``bench/out/adaptation.json``: ``{"scenes": [{"seed", "sequences": [{...}]}],
"adapted_after": {seed: sequences before the first with no adjusting step and one reach
attempt, or null}, "unit": {...}}``; each sequence's ``relearning`` lists its re-learnings
(samples, retired, carried_over, view_change_fit_px, set_size). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.common import FINGERPRINT, OperationClock, copy_of, ensure_trained, take_collisions
from bench.plots import pyplot, save
from noviced.master import Controller, DockResult
from noviced.robot import Robot, open_robot
from simrig.rig import Rig
from simrig.scene import Scene

if TYPE_CHECKING:
    from bench.results import Experiment

TIME_SCALE = 10.0
NEAR_SIDE_SEEDS = (3, 6, 10)  # targets reachable from the near edge (simrig.scene.from_seed)


def run(scenes: list[int], sequences: int, data_dir: Path | None, time_scale: float = TIME_SCALE) -> dict[str, Any]:
    if data_dir is not None:
        ensure_trained(data_dir)  # the run's shared store (trained once, its cost recorded)
    rig = Rig(Scene.from_seed(1), time_scale=time_scale)
    try:
        with open_robot(rig.info(), speed_pct=100) as robot:
            out = _run(rig, robot, scenes, sequences, data_dir)
            out["time_scale"] = time_scale
            return out
    finally:
        rig.close()


def _run(rig: Rig, robot: Robot, scenes: list[int], sequences: int, data_dir: Path | None) -> dict[str, Any]:
    base, arm = robot.base, robot.arm
    store_dir = data_dir or Path(tempfile.mkdtemp(prefix="novice-bench-"))
    trainer = Controller(robot, store_dir, fingerprint=FINGERPRINT, seed=0)
    started = time.monotonic()
    loaded = trainer.load()
    if not loaded:
        _say("training all five networks from nothing")
        trainer.train_all()
    trained_wall = time.monotonic() - started
    trainer.close()
    # training_wall_s: loading the store (networks_loaded) or, with none stored, training from nothing.
    out: dict[str, Any] = {"scenes": [], "adapted_after": {}, "training_wall_s": trained_wall,
                           "networks_loaded": loaded,
                           "perturbation": {"left": {"axis": "y", "deg": 4.0}, "right": {"axis": "x", "deg": 4.0}},
                           "unit": {"first_reach_error_px": "px (paper eq. 1, mean of both images)",
                                    "wall_s": "s", "robot_s": "s of robot time"}}
    for seed in scenes:
        # Each scene starts from the trained state: its controller learns on a copy of the store.
        controller = Controller(robot, copy_of(store_dir), fingerprint=FINGERPRINT, seed=seed)
        controller.load()
        rig.reset_cameras()
        rig.rotate_camera("left", "y", 4.0)
        rig.rotate_camera("right", "x", 4.0)
        rows: list[dict[str, Any]] = []
        try:
            for k in range(sequences):
                rig.reset_scene(Scene.from_seed(seed))
                # A stop latched while parking after the last dock is acknowledged, as an operator would.
                base.clear_faults()
                arm.clear_faults()
                parked = take_collisions(rig)  # the bench's parking after the last dock, not a dock's
                wall, robot_time = time.monotonic(), rig.clock.now()
                timed = OperationClock(rig.clock)
                try:
                    result = controller.dock(on_step=timed)
                except Exception as exc:  # noqa: BLE001 - a dock that raised is a failed sequence, not the end
                    result = DockResult(ok=False, reason=f"{type(exc).__name__}: {exc}", steps=[])
                held = bool(rig.truth()["target"]["held_and_lifted"])
                collisions = take_collisions(rig)
                rows.append({"sequence": k + 1, "ok": result.ok, "held": held, "reason": result.reason,
                             "first_reach_error_px": result.first_reach_error_px,
                             "adjust_steps": result.adjust_steps, "reach_attempts": result.reach_attempts,
                             "corrective_rotations": result.corrective_rotations,
                             "sweeps": sum(1 for s in result.steps if s["operation"] == "explore"),
                             # What each re-learning did: samples taken, old ones retired, and how
                             # many were carried over through the view's change (or swept anew).
                             "relearning": [{key: s.get(key) for key in ("samples", "retired", "carried_over",
                                                                         "view_change_fit_px", "set_size")}
                                            for s in result.steps if s["operation"] == "explore"],
                             "wall_s": time.monotonic() - wall, "robot_s": rig.clock.now() - robot_time,
                             "robot_s_by_operation": timed.finish(),
                             "collisions": collisions, "park_collisions_before": parked})
                _say(f"scene {seed} sequence {k + 1}: {rows[-1]}")
                try:
                    arm.open_gripper()
                    robot.park()
                except Exception as exc:  # noqa: BLE001 - the next sequence acknowledges and parks again
                    _say(f"scene {seed} sequence {k + 1}: parking failed: {exc}")
        finally:
            controller.close()
        clean = [r["sequence"] for r in rows
                 if r["ok"] and r["held"] and r["adjust_steps"] == 0 and r["reach_attempts"] == 1]
        out["adapted_after"][str(seed)] = (clean[0] - 1) if clean else None
        # The paper's clean sequence: no adjusting step and no corrective rotation either.
        spotless = [k for k in clean if rows[k - 1]["corrective_rotations"] == 0]
        out.setdefault("clean_after", {})[str(seed)] = (spotless[0] - 1) if spotless else None
        out["scenes"].append({"seed": seed, "sequences": rows})
    rig.reset_cameras()
    return out


def _say(text: str) -> None:
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.adaptation", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="one scene, three sequences")
    parser.add_argument("--sequences", type=int, default=6, help="docks per scene (the paper: 6)")
    parser.add_argument("--scenes", type=int, nargs="*", default=list(NEAR_SIDE_SEEDS))
    parser.add_argument("--data-dir", type=Path, help="the shared trained store (bench.common; trained into it "
                                                      "when empty)")
    parser.add_argument("--out", type=Path, default=Path("bench/out"))
    parser.add_argument("--time-scale", type=float, default=TIME_SCALE,
                        help=f"robot seconds per wall second (default {TIME_SCALE:g})")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    scenes, sequences = (args.scenes[:1], 3) if args.quick else (args.scenes, args.sequences)
    results = run(scenes, sequences, args.data_dir, args.time_scale)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "adaptation.json").write_text(json.dumps(results, indent=2, default=str))
    print("camera knock (left 4 deg about y, right 4 deg about x), online training on")
    print(f"{'scene':>5} {'seq':>3} {'grasped':>7} {'first px':>8} {'adjust':>6} {'reaches':>7} {'rotations':>9} "
          f"{'sweeps':>6} {'wall s':>6}")
    for scene in results["scenes"]:
        for r in scene["sequences"]:
            first = r["first_reach_error_px"]
            print(f"{scene['seed']:>5} {r['sequence']:>3} {r['ok'] and r['held']!s:>7} "
                  f"{first if first is None else round(first, 2)!s:>8} {r['adjust_steps']:>6} "
                  f"{r['reach_attempts']:>7} {r['corrective_rotations']:>9} {r['sweeps']:>6} {r['wall_s']:>6.0f}")
    print("sequences needed before one with no adjusting (paper: 3; target: 1):", results["adapted_after"])
    print("... and with no corrective rotation either (the paper's clean sequence):", results["clean_after"])
    print(f"written: {args.out / 'adaptation.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view (``bench.report``): per sequence, corrective rotations, adjusting
    steps and reach attempts over the scenes; sequences needed before a clean one (paper: 3)."""
    from bench.results import Experiment, collisions_with, seeds_text

    scenes = raw["scenes"]
    exp = Experiment("adaptation", "Adaptation with online training after a camera knock (left 4° about y, "
                     "right 4° about x)", "7, Figure 12", [int(s["seed"]) for s in scenes])
    longest = max((len(s["sequences"]) for s in scenes), default=0)
    exp.basis = (f"{seeds_text(exp.seeds, 'scene')} × {longest} sequences (docks of the same scene in a row after "
                 "the knock), each scene's controller learning on its own copy of the trained store; a "
                 "sequence's figure is over the scenes, its spread theirs")
    exp.over = f"{seeds_text(exp.seeds, 'scene')} × {longest} sequences"
    for k in range(1, longest + 1):
        rows = [r for s in scenes for r in s["sequences"] if r["sequence"] == k]
        exp.add(f"sequence {k}: adjusting steps", [r["adjust_steps"] for r in rows], "steps")
        exp.add(f"sequence {k}: reach attempts", [r["reach_attempts"] for r in rows], "reaches")
        exp.add(f"sequence {k}: corrective rotations", [r["corrective_rotations"] for r in rows], "turns")
        exp.add(f"sequence {k}: grasped and held", [1.0 if r["ok"] and r["held"] else 0.0 for r in rows], "fraction")
        if all("sweeps" in r for r in rows):
            exp.add(f"sequence {k}: re-learning sweeps", [r["sweeps"] for r in rows], "sweeps")
        if all("robot_s" in r for r in rows):
            exp.add(f"sequence {k}: robot time, the whole dock", [r["robot_s"] for r in rows], "s")
    after = [v for v in raw["adapted_after"].values() if v is not None]
    never = sum(1 for v in raw["adapted_after"].values() if v is None)
    exp.add("sequences before one with no adjusting step and one reach", after, "sequences", paper=3.0,
            headline=True, note=f"{never} scene(s) never adapted" if never else "",
            over=f"{seeds_text(exp.seeds, 'scene')} × {longest} sequences: {len(after)} adapted")
    if "clean_after" in raw:
        spotless = [v for v in raw["clean_after"].values() if v is not None]
        missing = sum(1 for v in raw["clean_after"].values() if v is None)
        exp.add("sequences before the paper's clean one (no adjusting step, one reach, no corrective rotation)",
                spotless, "sequences", paper=3.0, headline=True,
                note=f"{missing} of {len(raw['clean_after'])} scene(s) had no such sequence" if missing else "",
                over=f"{seeds_text(exp.seeds, 'scene')} × {longest} sequences: {len(spotless)} had one")
    # What the raw file calls training_wall_s is the trial controller's trainer.load() before the knock (with
    # an empty store it would be train_all()): bench.report gives it the shared store that bench.common has
    # trained, so it loads. Not the re-learning (that happens inside the first dock after the knock).
    trained_now = raw.get("networks_loaded") is False
    exp.add("before the knock: all five networks trained from nothing, wall time" if trained_now else
            "before the knock: the trained networks loaded from the store, wall time",
            [raw.get("training_wall_s")], "s", was="re-learning sweep and training, wall time",
            note="not the re-learning: the controller's start before the camera knock")
    docks = [r for s in scenes for r in s["sequences"]]
    swept = [r["robot_s"] for r in docks if r.get("sweeps") and "robot_s" in r]
    unswept = [r["robot_s"] for r in docks if r.get("sweeps") == 0 and "robot_s" in r]
    exp.add("robot time of a dock that ran a re-learning sweep (the whole dock)", swept, "s",
            note=f"{len(swept)} docks")
    exp.add("robot time of a dock with no re-learning sweep", unswept, "s", note=f"{len(unswept)} docks")
    timed = [r for r in docks if "robot_s_by_operation" in r]
    if timed:
        relearning = [r["robot_s_by_operation"].get("explore", 0.0) for r in timed if r.get("sweeps")]
        exp.add("re-learning (the sweep, its fitting and the drive back and forth), robot time per dock that ran it",
                relearning, "s", headline=True, note=f"{len(relearning)} docks; the robot time of the dock's "
                "explore operations", over=f"{len(relearning)} docks with a re-learning sweep")
    else:
        exp.add("re-learning (sweep and fitting) on its own, robot time", [], "s",
                note="not measured in this run: adaptation.json has each dock's whole robot time, not the "
                     "re-learning's")
    if any("collisions" in r for r in docks):
        counts = [collisions_with(r.get("collisions")) for r in docks]
        exp.add("arm collisions with the table or the platform per dock (rig truth)", counts, "collisions",
                note=f"{sum(counts)} in {len(docks)} docks")
    failed = [f"scene {s['seed']} sequence {r['sequence']}: {r['reason'] or 'not held'}" for s in scenes
              for r in s["sequences"] if not (r["ok"] and r["held"])]
    if failed:
        exp.notes.append("Failed: " + "; ".join(failed) + ".")
    exp.notes.append("Every sequence starts from the scene's start pose (up to 8° off the target), so corrective "
                     "rotations do not fall to zero; the paper's sequences continued from where the last ended.")
    exp.notes.append("The paper's clean sequence had no adjusting step and no corrective rotation; the row "
                     "\"sequences before one with no adjusting step and one reach\" does not ask the second (the "
                     "\"paper's clean one\" row does), and the sequences here made "
                     f"{min((r['corrective_rotations'] for r in docks), default=0)} to "
                     f"{max((r['corrective_rotations'] for r in docks), default=0)} corrective rotations.")
    exp.notes.append(f"Rig time scale {raw.get('time_scale', TIME_SCALE):g}: at 10 the serial lines' bytes, the "
                     "drivers' polls and the host's computing count ten times over in robot time (bench.realtime).")
    if swept:
        which = sorted({r["sequence"] for r in docks if r.get("sweeps")})
        text = (f"Re-learning: {len(swept)} of {len(docks)} docks ran a re-learning sweep (in sequence "
                f"{', '.join(map(str, which))})"
                + ("" if timed else "; the raw file records each dock's whole robot time only, so the "
                   "re-learning's own robot time is not measured in this run")
                + f". A dock with a sweep took {statistics.fmean(swept):.0f} s of robot time on average")
        if unswept:
            text += f", one without {statistics.fmean(unswept):.0f} s"
        relearned = [step for r in docks for step in r.get("relearning", [])]
        if relearned:
            carried = [step for step in relearned if step.get("carried_over")]
            fits = [step["view_change_fit_px"] for step in relearned if step.get("view_change_fit_px") is not None]
            text += (f". Of {len(relearned)} re-learnings, {len(carried)} carried the set over through the cameras' "
                     f"change of view (homographies fitted to "
                     f"{', '.join(f'{v:.2f}' for v in fits) or 'none'} px) instead of sweeping it anew")
        exp.notes.append(text + ".")
    exp.plots.append(_plot(scenes, out_dir))
    return exp


def _plot(scenes: list[dict[str, Any]], out_dir: Path) -> str:
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6, 3.4))
    for scene in scenes:
        seq = [r["sequence"] for r in scene["sequences"]]
        ax.plot(seq, [r["adjust_steps"] for r in scene["sequences"]], marker="o",
                label=f"scene {scene['seed']}: adjusting")
        ax.plot(seq, [r["corrective_rotations"] for r in scene["sequences"]], marker="x", linestyle=":",
                label=f"scene {scene['seed']}: rotations")
    ax.set_xlabel("sequence")
    ax.set_ylabel("count")
    ax.set_title("After the camera knock, online training on")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return save(fig, out_dir, "adaptation.png")
