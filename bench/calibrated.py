"""The classical calibrated peer on the same scenes (issue 5): an OpenCV stereo calibration from
a chessboard the arm holds, triangulation and analytic inverse kinematics with the nominal arm
geometry, beside NOVICE's trained reaching network, before and after perturbations.

How it is measured (everything on the rig through the real drivers):

1. Calibration, once, unperturbed: the rig clamps a chessboard to the gripper
   (``Rig.hold_board``, a ``simrig.scene.CalibrationBoard`` at a known offset in the gripper
   frame, rendered by PyBullet like the rest). With the robot backed off from the table
   (``training_backoff_mm``: docked, the lower postures put the board into the table top) the
   arm is commanded through a fixed set of postures (``POSES``; one that still ends in a
   collision stop is acknowledged, counted and left out); at each the two images are grabbed
   and the board's inner corners found (``cv2.findChessboardCorners`` + ``cornerSubPix``,
   ``bench.baselines.find_board``).
   ``bench.baselines.calibrate_from_board`` then fits each camera's intrinsics
   (``cv2.calibrateCamera``), places every corner in the platform frame by the arm's
   NOMINAL forward kinematics of the COMMANDED joints (``ArmBuild()``'s data-sheet lengths)
   and solves each camera's pose from all corners at once (``cv2.solvePnP``), with
   ``cv2.stereoCalibrate`` as a check of the stereo baseline. Nothing of the rig's true camera
   poses is read for it; the exact calibration (``simrig.calibration.calibration_of``) is read
   only afterwards to report how far the measured one is from it.
2. Reaching, in three conditions, on the same target placements (``bench.reaching
   .find_placements``): "unperturbed"; "cameras turned" (left camera 4 deg about its y axis,
   right 4 deg about its x axis, ``Rig.rotate_camera``); "forearm changed" (cameras reset,
   the forearm ``FOREARM_CHANGED_MM`` instead of 254 mm, ``Rig.set_arm_segment``). Neither
   method is recalibrated or retrained between conditions. Each reach is one open-loop
   motion: ``Skills(robot, nets, learn=False).reach()`` with the trained reaching network
   from the shared store (NOVICE) or with a ``CalibratedReacher`` on the measured calibration.
   A third method, ``ADJUSTED``, is NOVICE's reach followed by ``Skills.adjust`` (the
   controller's threshold at the gripper), judged where adjusting left the arm: NOVICE's
   error after adjusting beside the peer's, in the same run.
   The errors are judged by rig truth: px between the gripper's and the target's true image
   points (paper eq. 1, mean of both images) and mm from the grasp point to the target centre.

Output: ``OUT/calibrated.json``; ``summarize(raw, out_dir)`` gives the report's figures.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np

from bench.baselines import (
    ArmCalibration,
    BaselineError,
    BoardView,
    CalibratedReacher,
    Calibration,
    calibrate_from_board,
    find_board,
)
from bench.common import FINGERPRINT, acknowledge_stop, copy_of, ensure_trained, take_collisions
from bench.reaching import DOCKED_X_MM, SIDES, Session, find_placements, reach_once
from drivers import DriverError
from noviced.master import Controller
from noviced.skills import Skills
from simrig.calibration import calibration_of
from simrig.kinematics import GRASP_POINT_FROM_WRIST_MM
from simrig.scene import ArmBuild, CalibrationBoard

if TYPE_CHECKING:
    from bench.results import Experiment

KEY = "calibrated"
PEER = "calibrated (OpenCV)"
ADJUSTED = "NOVICE reach + adjust"  # NOVICE's reach followed by its adjusting, as a dock does it
CONDITIONS = ("unperturbed", "cameras turned", "forearm changed")
FOREARM_CHANGED_MM = 280.0
REGIONS = ("centre", "left", "right", "top", "bottom", "top-left", "bottom-right")
QUICK_REGIONS = ("centre", "left", "bottom-right")
# Board postures (waist, shoulder, elbow, wrist pitch, wrist roll; deg): the board in front of
# the cameras at several depths, turned about the vertical (waist), tilted (pitch) and rolled.
_BASE = [(0.0, 20.0, -40.0, 20.0), (0.0, 10.0, -20.0, 10.0), (0.0, 30.0, -60.0, 30.0), (0.0, 0.0, 0.0, 0.0),
         (0.0, 25.0, -30.0, 5.0)]
POSES = [(w, s, e, p + dp, r) for (_, s, e, p) in _BASE for (w, dp, r) in
         ((-10.0, 0.0, 0.0), (0.0, 15.0, 8.0), (10.0, -12.0, -8.0), (5.0, 25.0, 0.0))]
QUICK_POSES = POSES[::2]

_T0 = time.monotonic()


def say(message: str) -> None:
    sys.stderr.write(f"[calibrated {time.monotonic() - _T0:6.0f} s] {message}\n")
    sys.stderr.flush()


def nominal_arm() -> ArmCalibration:
    """What the arm's data sheet says (the rig's default build), not what the rig now has."""
    build = ArmBuild()
    return ArmCalibration(waist_x_mm=build.waist_x_mm, shoulder_height_mm=build.shoulder_height_mm,
                          upper_arm_mm=build.upper_arm_mm, forearm_mm=build.forearm_mm,
                          grasp_from_wrist_mm=GRASP_POINT_FROM_WRIST_MM)


def calibrate(session: Session, poses: Sequence[tuple[float, ...]]) -> tuple[Calibration, dict[str, Any]]:
    """Show the held board in every pose, find it in the images, fit the calibration.

    As a lab would, the board is shown with the robot backed off from the table
    (``training_backoff_mm``, as the controller trains): docked, the lower poses put the board
    and the gripper into the table top. The camera poses are fitted in the platform frame, so
    where the platform stands does not matter. A pose whose motion still ends in a collision
    stop is acknowledged, counted and left out (its commanded joints are not where the board is)."""
    rig, robot = session.rig, session.robot
    board = CalibrationBoard()
    wall0, robot0 = time.monotonic(), rig.clock.now()
    session.carry_robot(DOCKED_X_MM - robot.config.training_backoff_mm)
    take_collisions(rig)
    rig.hold_board(board)
    views, images, stopped = [], 0, []
    pair = None
    try:
        for joints in poses:
            try:
                robot.arm.move_to(list(joints))
            except DriverError as exc:
                if not acknowledge_stop(robot, exc):
                    raise
                stopped.append({"pose_deg": list(joints), "error": str(exc), "collisions": take_collisions(rig)})
                say(f"board pose {list(joints)}: collision stop, acknowledged, pose left out")
                continue
            pair = robot.cameras.grab(after=time.monotonic())
            images += 2
            found = {side: find_board(getattr(pair, side).image, board.pattern_size) for side in SIDES}
            views.append(BoardView(tuple(joints), found["left"], found["right"]))
    finally:
        robot.park()
        rig.drop_board()
        session.carry_robot(DOCKED_X_MM)
    collisions = [c for s in stopped for c in s["collisions"]] + take_collisions(rig)
    if pair is None:
        raise BaselineError(f"every one of the {len(poses)} board poses ended in a collision stop")
    size = (pair.left.image.shape[1], pair.left.image.shape[0])
    calibration, report = calibrate_from_board(views, board.corners_gripper_mm(), board.pattern_size, size,
                                               nominal_arm())
    report.update({"images": images, "poses": len(poses), "wall_s": round(time.monotonic() - wall0, 1),
                   "collision_stops": stopped, "collisions": len(collisions),
                   "platform_x_mm": DOCKED_X_MM - robot.config.training_backoff_mm,
                   "robot_s": round(rig.clock.now() - robot0, 1),
                   "found": {side: sum(v.corners(side) is not None for v in views) for side in SIDES},
                   "board": {"columns": board.columns, "rows": board.rows, "square_mm": board.square_mm,
                             "center_mm": list(board.center_mm)}})
    return calibration, report


def calibration_error(measured: Calibration, exact: dict[str, Any]) -> dict[str, Any]:
    """How far the measured calibration is from the rig's exact build (judging only)."""
    out: dict[str, Any] = {}
    for side in SIDES:
        cam, true = measured.camera(side), exact[side]
        out[side] = {"focal_px": round(cam.focal_px - true["focal_px"], 2), "cx_px": round(cam.cx - true["cx"], 2),
                     "cy_px": round(cam.cy - true["cy"], 2), "k1": round(cam.k1 - true["k1"], 4),
                     "position_mm": round(float(np.linalg.norm(np.subtract(cam.position_mm, true["position_mm"]))), 1),
                     "yaw_deg": round(cam.yaw_deg - true["yaw_deg"], 3),
                     "tilt_deg": round(cam.tilt_down_deg - true["tilt_down_deg"], 3),
                     "roll_deg": round(cam.roll_deg - true["roll_deg"], 3)}
    return out


def perturb(session: Session, condition: str) -> None:
    rig = session.rig
    rig.reset_cameras()
    rig.set_arm_segment("forearm_mm", ArmBuild().forearm_mm)
    if condition == "cameras turned":
        rig.rotate_camera("left", "y", 4.0)
        rig.rotate_camera("right", "x", 4.0)
    elif condition == "forearm changed":
        rig.set_arm_segment("forearm_mm", FOREARM_CHANGED_MM)
    session.shown()


def run(quick: bool, out_dir: Path, store: Path) -> dict[str, Any]:
    started = time.monotonic()
    cost = ensure_trained(store)
    regions = QUICK_REGIONS if quick else REGIONS
    poses = QUICK_POSES if quick else POSES
    out: dict[str, Any] = {
        "bench": KEY, "schema": 1, "quick": quick, "seeds": [0],
        "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "units": {"px_true": "px, paper eq. 1 from the rig's true image points, mean of both images",
                  "mm": "mm, rig ground truth, grasp point to target centre", "*_s": "s", "motions": "arm motions"},
        "conditions": list(CONDITIONS), "regions": list(regions),
        "perturbations": {"cameras turned": {"left": {"axis": "y", "deg": 4.0}, "right": {"axis": "x", "deg": 4.0}},
                          "forearm changed": {"forearm_mm": FOREARM_CHANGED_MM, "nominal_mm": ArmBuild().forearm_mm}},
        "novice_training_cost": {k: cost.get(k) for k in ("wall_s", "robot_s", "time_scale")},
    }
    trials: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-calibrated-") as tmp:
        session = Session(Path(tmp) / "rig")
        controller = None
        try:
            placements = find_placements(session.rig, session.robot, regions)
            out["placements"] = placements
            say(f"calibrating from {len(poses)} board poses")
            try:
                calibration, report = calibrate(session, poses)
            except BaselineError as exc:
                say(f"calibration failed: {exc}")
                calibration, report = None, {"error": str(exc)}
            out["calibration"] = report
            if calibration is not None:
                out["calibration"]["measured"] = calibration.to_dict()
                out["calibration"]["error_vs_exact"] = calibration_error(calibration, calibration_of(session.rig.scene))
                say(f"calibration: {json.dumps(report.get('stereo'))}; vs exact {out['calibration']['error_vs_exact']}")
            controller = Controller(session.robot, copy_of(store), fingerprint=FINGERPRINT, seed=0)
            if not controller.load():
                raise SystemExit("bench.calibrated: the shared store has no trained networks")
            novice_net = controller.nets.reaching
            skills = Skills(session.robot, controller.nets, learn=False)
            methods: list[tuple[str, Any, bool]] = [("novice", novice_net, False), (ADJUSTED, novice_net, True)]
            if calibration is not None:
                methods.append((PEER, CalibratedReacher(calibration), False))
            for condition in CONDITIONS:
                perturb(session, condition)
                for region in regions:
                    place = tuple(placements[region]["table_mm"])
                    for method, reacher, adjust in methods:
                        t0, r0 = time.monotonic(), session.rig.clock.now()
                        # An adjusted run's motions are counted as its adjusting steps and probes.
                        trial = {"condition": condition, "method": method, "region": region,
                                 **({} if adjust else {"motions": 1}),
                                 **reach_once(session, skills, reacher, place, adjust=adjust)}
                        trial["wall_s"] = round(time.monotonic() - t0, 1)
                        trial["robot_s"] = round(session.rig.clock.now() - r0, 1)
                        trials.append(trial)
                        figures = ", ".join(f"{k} {trial[k]:.1f}" for k in ("px_true", "mm") if trial[k] is not None)
                        say(f"{condition:15s} {region:12s} {method:20s} {'ok' if trial['ok'] else trial['reason']}"
                            f"{': ' + figures if figures else ''}")
                skills.nets.reaching = novice_net
            perturb(session, "unperturbed")
        finally:
            if controller is not None:
                controller.close()
            session.close()
    out["trials"] = trials
    out["wall_time_s"] = round(time.monotonic() - started, 1)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{KEY}.json").write_text(json.dumps(out, indent=1) + "\n")
    return out


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def print_table(raw: dict[str, Any]) -> None:
    cal = raw.get("calibration", {})
    print(f"calibration: {cal.get('images')} images, {cal.get('poses')} poses, robot {cal.get('robot_s')} s, "
          f"wall {cal.get('wall_s')} s; found {cal.get('found')}; stereo check {cal.get('stereo')}")
    print(f"{'condition':16s} {'method':22s} {'mean px':>8s} {'mean mm':>8s} {'ok':>5s}")
    methods = sorted({t["method"] for t in raw["trials"]}, key=lambda m: m != "novice")
    for condition in raw["conditions"]:
        for method in methods:
            mine = [t for t in raw["trials"] if t["condition"] == condition and t["method"] == method]
            px = _mean([t["px_true"] for t in mine if t["px_true"] is not None])
            mm = _mean([t["mm"] for t in mine if t["mm"] is not None])
            print(f"{condition:16s} {method:22s} {px if px is None else round(px, 1)!s:>8s} "
                  f"{mm if mm is None else round(mm, 1)!s:>8s} {sum(t['ok'] for t in mine)}/{len(mine)}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer board poses and placements (under 4 min)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out")
    parser.add_argument("--data-dir", type=Path, default=None, help="the shared store (default OUT/store)")
    args = parser.parse_args(argv)
    raw = run(args.quick, args.out, args.data_dir or args.out / "store")
    print_table(raw)
    return 0


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """Final reaching error by condition for both methods, the calibration's cost; one plot."""
    from bench.results import Experiment, collisions_with, seeds_text

    seeds = [int(s) for s in raw.get("seeds", [0])]
    exp = Experiment(KEY, "Calibrated peer (OpenCV stereo calibration + inverse kinematics) vs NOVICE reaching",
                     "5.3.1 (the traditional method), 6 (perturbations)", seeds)
    trials = raw["trials"]
    placements = len(raw.get("regions") or {t.get("region") for t in trials})
    exp.basis = (f"{seeds_text(seeds)} × {placements} placements: one open-loop reach per placement, condition and "
                 "method, one calibration; spread over the placements")
    exp.over = f"{seeds_text(seeds)} × {placements} placements"
    methods = ["novice"] + sorted({t["method"] for t in trials} - {"novice"})
    for condition in raw["conditions"]:
        for method in methods:
            mine = [t for t in trials if t["condition"] == condition and t["method"] == method]
            for key, unit in (("mm", "mm"), ("px_true", "px")):
                values = [t[key] for t in mine if t.get(key) is not None]
                failed = len(mine) - len(values)
                note = f"{failed} of {len(mine)} reaches made no motion or could not be judged" if failed else ""
                exp.add(f"final reach error, {condition}" + (" (true image points)" if unit == "px" else ""),
                        values, unit, method=method, headline=unit == "mm" and condition in ("unperturbed",
                                                                                            "cameras turned"),
                        note=note if values else (note or "no reaches"))
            if method == ADJUSTED:
                adjusted = [t for t in mine if "adjust_steps" in t]
                exp.add(f"adjusting steps per run, {condition}", [t["adjust_steps"] for t in adjusted], "steps",
                        method=method, better="lower", headline=condition == "unperturbed",
                        note=f"{len(adjusted)} of {len(mine)} runs adjusted (the rest: no reach to adjust from); "
                             f"ended under the threshold: {sum(bool(t['ok']) for t in adjusted)}")
                exp.add(f"probe motions per run (measured Jacobian), {condition}",
                        [t["adjust_probes"] for t in adjusted], "motions", method=method, better="lower")
            else:
                exp.add(f"motions per reach, {condition}", [t["motions"] for t in mine], "motions", method=method,
                        note="Skills.reach() is one open-loop arm motion (by construction, not counted on the rig)")
            if any("collisions" in t for t in mine):
                counts = [collisions_with(t.get("collisions")) for t in mine]
                exp.add(f"arm collisions with the table or the platform per reach, {condition} (rig truth)", counts,
                        "collisions", method=method, note=f"{sum(counts)} in {len(mine)} reaches")
    cal = raw.get("calibration", {})
    if "images" in cal:
        exp.add("calibration images taken", [cal["images"]], "images", method=PEER)
        if "collisions" in cal:
            exp.add("calibration board poses ended by a collision stop", [len(cal.get("collision_stops", []))],
                    "poses", method=PEER, better="lower",
                    note=f"of {cal['poses']}, shown with the robot {cal.get('platform_x_mm')} mm from the origin "
                         f"(backed off the table); {cal['collisions']} collisions recorded in all")
        exp.add("calibration robot time", [cal["robot_s"]], "s", method=PEER)
        exp.add("calibration wall time", [cal["wall_s"]], "s", method=PEER)
        for side in SIDES:
            if side in cal:
                exp.add(f"calibration {side} camera reprojection RMS through the nominal arm",
                        [cal[side]["pose_rms_px"]], "px", method=PEER)
        error = cal.get("error_vs_exact", {})
        for side in SIDES:
            if side in error:
                exp.add(f"calibration {side} camera position error vs rig truth", [error[side]["position_mm"]], "mm",
                        method=PEER)
    training = raw.get("novice_training_cost", {})
    if training.get("robot_s") is not None:
        exp.add("training robot time (all five networks, shared store)", [training["robot_s"]], "s")
    exp.notes.append(f"One open-loop reach per placement and condition, the same placements for every method; "
                     f"'{ADJUSTED}' is NOVICE's reach followed by Skills.adjust (the heuristic, paper eq. 8, with its "
                     f"measured-Jacobian fallback; the controller's adjust_threshold_mm at the gripper by the pads' "
                     f"scale; at most max_adjust_steps), judged where adjusting left the arm; errors judged by rig "
                     f"truth. Neither method is recalibrated or retrained after a "
                     "perturbation (NOVICE with learn=False), so this shows how each degrades, not how NOVICE adapts "
                     "(bench.adaptation does that).")
    exp.notes.append("The calibration uses only images, the commanded joints and the nominal (data-sheet) arm "
                     "geometry: a chessboard clamped to the gripper at a known offset, cv2.calibrateCamera for "
                     "intrinsics (one radial term), cv2.solvePnP over all corners placed by nominal forward kinematics "
                     "for each camera's pose, cv2.stereoCalibrate as a check. The paper gives no figures for the "
                     "calibrated method.")
    hidden = sum(t.get("reason") == "gripper not seen after reaching" for t in trials)
    if hidden:
        exp.notes.append(f"{hidden} of {len(trials)} reaches ended with the gripper's pads not found by vision "
                         "(hidden behind the target); their rig-truth errors are counted.")
    stereo = cal.get("stereo")
    if stereo:
        exp.notes.append(f"Stereo check: cv2.stereoCalibrate baseline {stereo['baseline_mm']:.0f} mm vs "
                         f"{stereo['baseline_through_arm_mm']:.0f} mm between the two poses found through the arm "
                         "(the rig's is 600 mm).")
    if "error" in cal:
        exp.notes.append(f"The calibration failed: {cal['error']}")
    exp.plots.append(_plot(raw, methods, out_dir))
    return exp


def _plot(raw: dict[str, Any], methods: list[str], out_dir: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conditions = list(raw["conditions"])
    fig, ax = plt.subplots(figsize=(7, 4))
    width = 0.8 / max(1, len(methods))
    for k, method in enumerate(methods):
        means, spreads = [], []
        for condition in conditions:
            values = [t["mm"] for t in raw["trials"] if t["condition"] == condition and t["method"] == method
                      and t.get("mm") is not None]
            means.append(float(np.mean(values)) if values else 0.0)
            spreads.append(float(np.std(values)) if len(values) > 1 else 0.0)
        ax.bar(np.arange(len(conditions)) + (k - (len(methods) - 1) / 2) * width, means, width, yerr=spreads,
               capsize=3, label=method)
    ax.set_xticks(np.arange(len(conditions)))
    ax.set_xticklabels(conditions)
    ax.set_ylabel("final reach error (mm, rig truth)")
    ax.set_title(f"One open-loop reach ({ADJUSTED}: then adjusting), no recalibration / retraining")
    ax.legend()
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    name = f"{KEY}.png"
    fig.savefig(out_dir / name, dpi=100)
    plt.close(fig)
    return name


if __name__ == "__main__":
    raise SystemExit(main())
