"""Turning networks (paper 5.2, experiment 7): one centering turn and one paralleling turn
from several start headings, near the table and far from it, with each of the three
turning methods, and what is left of the error after that one turn.

Run ``python -m bench.turning [--quick] [--out DIR] [--data-dir STORE]``. Writes
``DIR/turning.json`` and prints the table. Nothing is asserted.

The methods (all from the same trained store, ``bench.common.ensure_trained``):

* ``novice`` — the pre-processed 2-4-1 networks (paper 5.2.1, Figure 4): ``nets.centering``,
  ``nets.paralleling``.
* ``gaussian`` — the same inputs into a 15-unit Gaussian output layer (paper 5.2.2, eq. 6):
  ``nets.extra["centering_gaussian"]`` / ``["paralleling_gaussian"]``; ``Controller.train_all``
  trains them on the very turns the pre-processed nets learn from.
* ``linear`` — linear interpolation of geometry measurements (paper 5.2.2):
  ``bench.baselines.linear_centering()`` / ``linear_paralleling()`` (mode "sum"). Baselines
  are not stored, so each is fitted here from the stored pre-processed net's own training
  set (the same observed turns ``train_turning`` fed it: x = the change of the two
  measurements, y = the rotation), sample by sample through ``add`` as ``train_turning``
  would (``tests/test_baselines.py`` fits it by passing it to ``train_turning``; this gives the
  same samples without turning the robot again).

How it is measured
------------------
* One rig (time scale 10), the standard scene (``simrig.scene.Scene()``: table square to the
  world x axis, near edge at x = 1350 mm, target at (1480, 0) mm on it), the real drivers
  (``noviced.robot.open_robot``) and ``noviced.vision``; the arm parked out of view. The
  networks were trained in another scene (``bench.common.TRAINING_SEED``), as a robot that
  trained once and then docks anywhere.
* Start poses: the robot carried (``rig.move_robot``) to x on the table's centre line
  (near: ``NEAR_X_MM``, 70 mm short of the edge with its bumper; far: ``FAR_X_MM``; full mode
  adds ``MID_X_MM``) and turned by each start offset from facing the target, which is also
  square to the edge here. An offset is kept only if the rig's camera model (true pose)
  shows the target ``MARGIN_PX`` inside both images (centering); the edge's visibility is
  left to the robot's vision (a look that misses it is counted).
* One turn: ``Skills(robot, nets, learn=False).center()`` / ``.parallel(max_turns=1)`` with
  the method's model in ``nets.centering`` / ``nets.paralleling`` (so the very code the
  controller docks with, and no sample is learnt), then one more ``robot.look()``. From the
  same start pose every method turns once, in turn.
* Residuals, from the robot's own vision after the turn: centering, the centre error
  (T_LX - M_X + T_RX - M_X) / 2 in px (what ``Skills.center_error`` measures); paralleling,
  the mean edge slope (S_L + S_R) / 2 (the paper's desired slope is zero; square to the
  edge the converging cameras see equal and opposite slopes, so their mean is what goes to
  zero). From rig truth: centering, the target's bearing from the platform's centre
  relative to its heading (deg; 0 = centred); paralleling, the heading relative to the
  table's near edge normal (deg; 0 = square); also the true image points and slopes.
  Figures are the means of absolute values over the start offsets (spread: their
  standard deviation), per method, operation and distance.

JSON (``"schema": 1``): quick, started_utc, wall_time_s, seeds, scene, distances_mm {name: x},
offsets_deg, methods, fit {linear: {centering: {samples, ratio}, paralleling: {...}}},
trials [{operation, method, distance, x_mm, offset_deg, ok, reason, rotation_deg,
true_rotation_deg, before: {vision_px | vision_slope, true_deg, true_px | true_slope},
after: {...}}], summary {operation: {distance: {method: {residual_*: {mean, std, n}}}}},
units.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import logging
import math
import shutil
import statistics
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.baselines import LinearTurning, linear_centering, linear_paralleling
from bench.common import FINGERPRINT, TRAINING_SEED, copy_of, ensure_trained
from bench.plots import pyplot, save
from noviced.master import Controller, TrainingPlan
from noviced.nets import Network
from noviced.robot import Robot, open_robot
from noviced.skills import Networks, Skills
from noviced.vision import StereoFeatures
from simrig.rig import Rig
from simrig.scene import Scene

if TYPE_CHECKING:
    from bench.results import Experiment

TIME_SCALE = 10.0
RIG_SEED = 0
NEAR_X_MM = 900.0  # platform front at 1280 mm: 70 mm short of the near edge (1350 mm)
MID_X_MM = 600.0
FAR_X_MM = 250.0
OFFSETS_QUICK = (-8.0, -4.0, 4.0, 8.0)
OFFSETS_FULL = (-12.0, -9.0, -6.0, -3.0, 3.0, 6.0, 9.0, 12.0)
MARGIN_PX = 12.0
METHODS = ("novice", "gaussian", "linear")
OPERATIONS = ("centering", "paralleling")
SIDES = ("left", "right")
PAPER_5_2 = ("the Gaussian network did not perform noticeably better than the pre-processed network; "
             "linear interpolation's performance was seen to be more sensitive to target or table edge proximity "
             "than the neural network method (paper 5.2.2, no figures given)")

_T0 = time.monotonic()


def say(message: str) -> None:
    sys.stderr.write(f"[turning {time.monotonic() - _T0:6.0f} s] {message}\n")
    sys.stderr.flush()


def fit_linear(net: Network, baseline: LinearTurning) -> dict[str, Any]:
    """The baseline fed the turns ``net`` learnt from (its training set, in physical units).
    ``baseline`` should keep its samples as ``net`` does (``linear_for``)."""
    _, x, y = net.training_set.view()
    for xi, yi in zip(x, y):
        baseline.add(xi, yi, source="training")
    return {"samples_offered": int(len(x)), "samples_kept": len(baseline.training_set),
            "input_span": float(np.asarray(baseline.training_set.input_scale).reshape(-1)[0]),
            "ratio_per_deg": [float(r) for r in baseline.ratios()]}


def linear_for(operation: str, net: Network) -> LinearTurning:
    """The baseline for ``operation``, its set keeping near-duplicates as ``net``'s does:
    the same input span, so the same supersede radius. (``linear_paralleling``'s default
    span, 2.0, would merge turns about 2 degrees apart on the rig's cameras, where the
    network's 0.6 keeps turns about half a degree apart.)"""
    span = float(np.asarray(net.training_set.input_scale).reshape(-1)[0])
    if operation == "centering":
        return linear_centering(image_width=int(round(span)))
    return linear_paralleling(slope_span=span)


def _centre_px(features: StereoFeatures) -> float | None:
    left, right = features.left.target, features.right.target
    if left is None or right is None:
        return None
    return ((left[0] - features.left.centre_x) + (right[0] - features.right.centre_x)) / 2.0


def _mean_slope(features: StereoFeatures) -> float | None:
    left, right = features.left.edge_slope, features.right.edge_slope
    if left is None or right is None:
        return None
    return (left + right) / 2.0


def _wrap(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def _truth(rig: Rig) -> dict[str, Any]:
    """What the bench judges by: true bearing, heading to the table, image points, slopes."""
    truth = rig.truth()
    pose = truth["platform"]["pose"]
    target = truth["target"]["position_mm"]
    bearing = math.degrees(math.atan2(target[1] - pose["y_mm"], target[0] - pose["x_mm"]))
    image = truth["image"]
    cx = {side: rig.world.cameras[side].principal_point[0] for side in SIDES}
    seen = all(image[s]["target_visible"] for s in SIDES)
    left, right = (truth["edges"][s].get("slope") if truth["edges"][s] else None for s in SIDES)
    return {
        "heading_deg": pose["heading_deg"],
        "bearing_error_deg": _wrap(bearing - pose["heading_deg"]),
        "square_error_deg": _wrap(pose["heading_deg"] - rig.scene.table.yaw_deg),
        "centre_px": (sum(image[s]["target"][0] - cx[s] for s in SIDES) / 2.0) if seen else None,
        "mean_slope": (left + right) / 2.0 if left is not None and right is not None else None,
    }


def _edge_distance_mm(scene: Scene, x_mm: float, y_mm: float) -> float:
    """Perpendicular distance from a platform centre to the table's near edge line."""
    t = scene.table
    yaw = math.radians(t.yaw_deg)
    normal = (math.cos(yaw), math.sin(yaw))  # into the table
    return (t.x_mm - x_mm) * normal[0] + (t.y_mm - y_mm) * normal[1] - t.depth_mm / 2


def geometry(scene: Scene, x_mm: float, y_mm: float = 0.0) -> dict[str, float]:
    return {"target_mm": math.hypot(scene.target.x_mm - x_mm, scene.target.y_mm - y_mm),
            "near_edge_mm": _edge_distance_mm(scene, x_mm, y_mm)}


def training_geometry(cost: dict[str, Any]) -> dict[str, Any] | None:
    """Roughly where ``Controller.train_all`` made its turns: the training scene's start pose,
    moved ahead by the closest legal distance found while approaching less
    ``TrainingPlan.turning_behind_legal_mm`` (odometry, so within a few centimetres)."""
    legal = next((r.get("closest_legal_mm") for r in cost.get("reports", []) if r.get("closest_legal_mm")), None)
    if legal is None:
        return None
    scene = Scene.from_seed(int(cost.get("scene_seed", TRAINING_SEED)))
    ahead = max(0.0, float(legal) - TrainingPlan().turning_behind_legal_mm)
    heading = math.radians(scene.robot.heading_deg)
    x, y = scene.robot.x_mm + ahead * math.cos(heading), scene.robot.y_mm + ahead * math.sin(heading)
    return {"x_mm": x, "y_mm": y, "closest_legal_mm": float(legal), **geometry(scene, x, y)}


def _target_in_view(rig: Rig, x_mm: float, heading_deg: float) -> bool:
    target = rig.scene.target
    point = np.array([target.x_mm, target.y_mm, rig.scene.table.height_mm + target.height_mm / 2])
    pose = (x_mm, 0.0, math.radians(heading_deg))
    return all(cam.in_image(cam.project(point, pose), margin=MARGIN_PX) for cam in rig.world.cameras.values())


def one_turn(rig: Rig, robot: Robot, skills: Skills, operation: str) -> dict[str, Any]:
    """The method's one turn from where the robot stands; before and after, vision and truth."""
    before_truth = _truth(rig)
    features = robot.look()
    row: dict[str, Any] = {"ok": False, "reason": "", "rotation_deg": None, "true_rotation_deg": None}
    if operation == "centering":
        row["before"] = {"vision_px": _centre_px(features), "true_deg": before_truth["bearing_error_deg"],
                         "true_px": before_truth["centre_px"]}
        result = skills.center(features)
    else:
        row["before"] = {"vision_slope": _mean_slope(features), "true_deg": before_truth["square_error_deg"],
                         "true_slope": before_truth["mean_slope"]}
        result = skills.parallel(features, max_turns=1)
    row["ok"], row["reason"] = result.ok, result.reason
    if not result.ok:
        return row
    row["rotation_deg"] = float(result.data.get("rotation_deg", 0.0))
    if operation == "paralleling":
        row["turns"] = int(result.data.get("turns", 0))
    after = robot.look()
    after_truth = _truth(rig)
    row["true_rotation_deg"] = _wrap(after_truth["heading_deg"] - before_truth["heading_deg"])
    if operation == "centering":
        row["after"] = {"vision_px": _centre_px(after), "true_deg": after_truth["bearing_error_deg"],
                        "true_px": after_truth["centre_px"]}
        if row["after"]["vision_px"] is None:
            row["reason"] = "target not seen in both images after the turn"
    else:
        row["after"] = {"vision_slope": _mean_slope(after), "true_deg": after_truth["square_error_deg"],
                        "true_slope": after_truth["mean_slope"]}
        if row["after"]["vision_slope"] is None:
            row["reason"] = "table edge not seen in both images after the turn"
    return row


def _models(nets: Networks, linear: dict[str, LinearTurning]) -> dict[str, tuple[Any, Any]]:
    return {"novice": (nets.centering, nets.paralleling),
            "gaussian": (nets.extra["centering_gaussian"], nets.extra["paralleling_gaussian"]),
            "linear": (linear["centering"], linear["paralleling"])}


def run(quick: bool, data_dir: Path, out_dir: Path) -> dict[str, Any]:
    started = time.monotonic()
    cost = ensure_trained(data_dir)
    distances = {"near": NEAR_X_MM, "mid": MID_X_MM, "far": FAR_X_MM}
    offsets = OFFSETS_QUICK if quick else OFFSETS_FULL
    out: dict[str, Any] = {
        "bench": "turning", "schema": 1, "quick": quick,
        "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "seeds": [RIG_SEED], "training_scene_seed": TRAINING_SEED,
        "training_wall_s": cost.get("wall_s"),
        "scene": "simrig.scene.Scene() (standard: table yaw 0, near edge x = 1350 mm, target (1480, 0) mm)",
        "time_scale": TIME_SCALE, "distances_mm": distances, "offsets_deg": list(offsets),
        "geometry": {name: geometry(Scene(), x) for name, x in distances.items()},
        "training_geometry": training_geometry(cost),
        "methods": list(METHODS), "paper": PAPER_5_2,
        "units": {"vision_px": "px (centre error, mean of both images)", "vision_slope": "rows per column (mean slope)",
                  "true_deg": "deg (rig truth: bearing error for centering, heading off square for paralleling)",
                  "true_px": "px (rig truth image points)", "true_slope": "rows per column (rig truth)",
                  "rotation_deg": "deg commanded", "true_rotation_deg": "deg turned (rig truth)"},
    }
    trials: list[dict[str, Any]] = []
    rig = Rig(Scene(), time_scale=TIME_SCALE, seed=RIG_SEED)
    try:
        with open_robot(rig.info(), speed_pct=100) as robot:
            private = copy_of(data_dir)
            controller = Controller(robot, private, fingerprint=FINGERPRINT, seed=0, learn=False)
            try:
                if not controller.load():
                    raise SystemExit(f"bench.turning: no trained networks in {data_dir}")
                nets = controller.nets
                linear = {"centering": linear_for("centering", nets.centering),
                          "paralleling": linear_for("paralleling", nets.paralleling)}
                out["fit"] = {"linear": {"centering": fit_linear(nets.centering, linear["centering"]),
                                         "paralleling": fit_linear(nets.paralleling, linear["paralleling"])},
                              "network_samples": {n.name: len(n.training_set) for n in
                                                  (nets.centering, nets.paralleling, *nets.extra.values())}}
                say(f"linear fit: {out['fit']['linear']}")
                models = _models(nets, linear)
                robot.park()
                target = rig.scene.target
                for distance, x_mm in distances.items():
                    facing = math.degrees(math.atan2(target.y_mm, target.x_mm - x_mm))
                    for offset in offsets:
                        heading = facing + offset
                        visible = _target_in_view(rig, x_mm, heading)
                        for operation in OPERATIONS:
                            if operation == "centering" and not visible:
                                say(f"{distance} {offset:+.0f} deg: target not {MARGIN_PX:g} px inside both images; "
                                    "centering skipped")
                                continue
                            for method in METHODS:
                                centering, paralleling = models[method]
                                skills = Skills(robot, Networks(nets.approaching, centering, paralleling,
                                                                nets.reaching, nets.adjusting), learn=False)
                                rig.move_robot(x_mm, 0.0, heading)
                                trial = {"operation": operation, "method": method, "distance": distance,
                                         "x_mm": x_mm, "offset_deg": offset, "start_heading_deg": heading}
                                try:
                                    trial.update(one_turn(rig, robot, skills, operation))
                                except Exception as exc:  # noqa: BLE001 - counted, the others still run
                                    trial.update(ok=False, reason=f"{type(exc).__name__}: {exc}")
                                    robot.base.clear_faults()
                                trials.append(trial)
                                say(_line(trial))
            finally:
                controller.close()
                shutil.rmtree(private.parent, ignore_errors=True)
    finally:
        rig.close()
    out["trials"] = trials
    out["summary"] = summarise(trials, list(distances))
    out["wall_time_s"] = round(time.monotonic() - started, 1)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "turning.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    out["_path"] = str(path)
    return out


def _line(trial: dict[str, Any]) -> str:
    head = f"{trial['operation']:11s} {trial['distance']:4s} {trial['offset_deg']:+5.0f} deg {trial['method']:8s}"
    if not trial.get("after"):
        return f"{head} {trial.get('reason')}"
    key = "vision_px" if trial["operation"] == "centering" else "vision_slope"
    b, a = trial["before"], trial["after"]

    def fmt(v: float | None) -> str:
        return "-" if v is None else f"{v:.3g}"

    return (f"{head} turned {trial['rotation_deg']:+.2f} (true {trial['true_rotation_deg']:+.2f}) deg; "
            f"{key} {fmt(b[key])} -> {fmt(a[key])}, true {b['true_deg']:+.2f} -> {a['true_deg']:+.2f} deg")


def _stat(values: list[float | None]) -> dict[str, Any]:
    got = [abs(float(v)) for v in values if v is not None]
    return {"mean": statistics.fmean(got) if got else None, "std": statistics.stdev(got) if len(got) > 1 else None,
            "n": len(got)}


def _signed(values: list[float]) -> dict[str, Any]:
    return {"mean": statistics.fmean(values) if values else None,
            "std": statistics.stdev(values) if len(values) > 1 else None, "n": len(values)}


def _turn_ratio(trial: dict[str, Any]) -> float | None:
    """The turn made over the turn needed (rig truth): 1 is exact, above 1 overshoots."""
    before, after = trial["before"]["true_deg"], trial["after"]["true_deg"]
    return 1.0 - after / before if abs(before) > 0.5 else None


def summarise(trials: list[dict[str, Any]], distances: list[str]) -> dict[str, Any]:
    summary: dict[str, Any] = {}
    for operation in OPERATIONS:
        vision = "vision_px" if operation == "centering" else "vision_slope"
        true_image = "true_px" if operation == "centering" else "true_slope"
        by_distance: dict[str, Any] = {}
        for distance in [*distances, "all"]:
            by_method = {}
            for method in METHODS:
                mine = [t for t in trials if t["operation"] == operation and t["method"] == method
                        and (distance == "all" or t["distance"] == distance)]
                done = [t for t in mine if t.get("after")]
                by_method[method] = {
                    "attempts": len(mine), "turned": len(done),
                    "failed": {t["reason"]: sum(1 for u in mine if u["reason"] == t["reason"]) for t in mine
                               if t["reason"]},
                    "start_" + vision: _stat([t["before"][vision] for t in mine if t.get("before")]),
                    "start_true_deg": _stat([t["before"]["true_deg"] for t in mine if t.get("before")]),
                    "residual_" + vision: _stat([t["after"][vision] for t in done]),
                    "residual_" + true_image: _stat([t["after"][true_image] for t in done]),
                    "residual_true_deg": _stat([t["after"]["true_deg"] for t in done]),
                    "remaining_fraction": _stat([t["after"]["true_deg"] / t["before"]["true_deg"] for t in done
                                                 if abs(t["before"]["true_deg"]) > 0.5]),
                    "turn_ratio": _signed([r for r in map(_turn_ratio, done) if r is not None]),
                }
            by_distance[distance] = by_method
        summary[operation] = by_distance
    return summary


def print_tables(out: dict[str, Any]) -> None:
    print(f"bench.turning: one turn per method (rig time scale {out['time_scale']:g}, standard scene, networks trained "
          f"in scene {out['training_scene_seed']}); start offsets {out['offsets_deg']} deg from facing the target")
    lin = out["fit"]["linear"]
    geo = out["geometry"]
    print("distances (platform centre to target / to the near edge): "
          + ", ".join(f"{name} {g['target_mm']:.0f} / {g['near_edge_mm']:.0f} mm" for name, g in geo.items())
          + (f"; the training turns: about {out['training_geometry']['target_mm']:.0f} / "
             f"{out['training_geometry']['near_edge_mm']:.0f} mm" if out.get("training_geometry") else ""))
    print(f"linear fit from the stored turns: centering {lin['centering']['samples_kept']} turns, "
          f"{lin['centering']['ratio_per_deg'][0]:.2f} px/deg (summed); paralleling "
          f"{lin['paralleling']['samples_kept']} turns, "
          f"{lin['paralleling']['ratio_per_deg'][0]:.4f} slope/deg (summed)")
    for operation, vision, unit in (("centering", "vision_px", "px"), ("paralleling", "vision_slope", "slope")):
        true_image = "true_px" if operation == "centering" else "true_slope"
        print(f"\n{operation}: |residual| after one turn, mean ± sd over start offsets; left = |after / before|, "
              "made/needed = the true turn over the turn needed (n turned / attempts)")
        print(f"  {'distance':8s} {'method':9s} {'start deg':>10s} {'vision ' + unit:>16s} {'true ' + unit:>16s} "
              f"{'true deg':>14s} {'left':>6s} {'made/needed':>12s}  failures")
        for distance, methods in out["summary"][operation].items():
            for method, s in methods.items():
                def cell(stat: dict[str, Any], digits: int = 2) -> str:
                    if stat["mean"] is None:
                        return "-"
                    sd = "" if stat["std"] is None else f" ± {stat['std']:.{digits}f}"
                    return f"{stat['mean']:.{digits}f}{sd}"

                d = 2 if operation == "centering" else 4
                left = s["remaining_fraction"]["mean"]
                print(f"  {distance:8s} {method:9s} {cell(s['start_true_deg'], 1):>10s} "
                      f"{cell(s['residual_' + vision], d):>16s} {cell(s['residual_' + true_image], d):>16s} "
                      f"{cell(s['residual_true_deg']):>14s} {'-' if left is None else f'{left:.0%}':>6s} "
                      f"{cell(s['turn_ratio']):>12s}  "
                      f"{s['turned']}/{s['attempts']} {s['failed'] or ''}")
    print(f"\npaper 5.2: {out['paper']}")
    print(f"JSON: {out['_path']}   wall time {out['wall_time_s']:.0f} s (training included if it ran: "
          f"{out.get('training_wall_s') or 0:.0f} s when the store was made)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.turning", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 start offsets instead of 8 (about a minute)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out")
    parser.add_argument("--data-dir", type=Path, help="the shared trained store (default OUT/store)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    out = run(args.quick, args.data_dir or args.out / "store", args.out)
    print_tables(out)
    return 0


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view: per operation, distance and method the residual after one turn
    (vision and truth); the pre-processed network is ``novice``, the others are peers."""
    from bench.results import Experiment, seeds_text

    seeds = [int(s) for s in raw["seeds"]]
    exp = Experiment("turning", "Turning: one centering / paralleling turn, pre-processed vs Gaussian-output "
                     "network vs linear interpolation", "5.2 (5.2.1, 5.2.2)", seeds)
    trials = raw["trials"]
    distances = list(raw["distances_mm"])
    exp.basis = (f"{seeds_text(seeds)}: {len(raw['offsets_deg'])} start offsets × {len(distances)} distances, one "
                 "turn each, per operation and method; spread over the turns")
    for operation, vision, unit in (("centering", "vision_px", "px"), ("paralleling", "vision_slope", "slope")):
        true_name = "bearing error" if operation == "centering" else "heading off square"
        for distance in ["all distances", *distances]:
            for method in METHODS:
                mine = [t for t in trials if t["operation"] == operation and t["method"] == method
                        and distance in ("all distances", t["distance"])]
                done = [t for t in mine if t.get("after")]
                failed = len(mine) - len(done)
                note = f"{failed} turn(s) not made or not measurable" if failed else ""
                exp.add(f"{operation}, {distance}: residual {true_name} after one turn (truth)",
                        [abs(t["after"]["true_deg"]) for t in done], "deg", method=method,
                        headline=distance == "all distances", note=note,
                        over=f"{seeds_text(seeds)}, {len(done)} turns")
                exp.add(f"{operation}, {distance}: turn made / turn needed (truth; 1 exact, over 1 overshoots)",
                        [_turn_ratio(t) for t in done], "ratio", method=method, note=note)
                exp.add(f"{operation}, {distance}: residual {'centre error' if unit == 'px' else 'mean slope'} "
                        f"after one turn (vision)",
                        [abs(t["after"][vision]) if t["after"][vision] is not None else None for t in done],
                        unit if unit == "px" else "rows/column", method=method, note=note)
    for operation in OPERATIONS:
        starts = [abs(t["before"]["true_deg"]) for t in trials if t["operation"] == operation and t.get("before")
                  and t["method"] == "novice"]
        exp.add(f"{operation}: start error (truth)", starts, "deg")
    lin = raw.get("fit", {}).get("linear", {})
    exp.notes.append("One turn each from the same start poses (robot carried there on the table's centre line, "
                     "turned by each start offset); residual = |error| after it, mean over the offsets, spread their "
                     "standard deviation. Methods: novice = the pre-processed 2-4-1 nets; gaussian = the 15-unit "
                     "Gaussian-output nets trained on the same turns; linear = bench.baselines.LinearTurning fitted "
                     f"from those same stored turns ({lin.get('centering', {}).get('samples_kept', '?')} centering, "
                     f"{lin.get('paralleling', {}).get('samples_kept', '?')} paralleling).")
    geo = raw.get("geometry", {})
    trained = raw.get("training_geometry")
    exp.notes.append("Distances, platform centre to the target / to the table's near edge: "
                     + ", ".join(f"{name} {g['target_mm']:.0f} / {g['near_edge_mm']:.0f} mm" for name, g in geo.items())
                     + f". The networks were trained in another scene (seed {raw.get('training_scene_seed')})"
                     + (f", turning about {trained['target_mm']:.0f} / {trained['near_edge_mm']:.0f} mm away"
                        if trained else "") + "; this is the standard scene.")
    exp.notes.append("Paper 5.2.2 gives no figures: " + raw.get("paper", PAPER_5_2) + ".")
    for operation in OPERATIONS:
        parts = []
        for method in METHODS:
            ratios = []
            for distance in distances:
                got = [r for t in trials if t["operation"] == operation and t["method"] == method
                       and t["distance"] == distance and t.get("after") for r in [_turn_ratio(t)] if r is not None]
                ratios.append(f"{statistics.fmean(got):.2f}" if got else "-")
            parts.append(f"{method} {' / '.join(ratios)}")
        exp.notes.append(f"{operation}: turn made / turn needed at {' / '.join(distances)}: " + "; ".join(parts)
                         + ". None of the three is given anything that depends on the distance (their inputs are "
                         "image differences) and all learnt from the same turns made at one distance, so a "
                         "difference between the methods here, not the distance effect itself, is what would "
                         "tell them apart.")
    exp.notes.append("Paralleling's vision residual is the mean of the two slopes (the skill's own error): "
                     "square to the edge the converging cameras see equal and opposite slopes, so their mean, "
                     "not each, goes to zero.")
    exp.plots.append(_plot(raw, out_dir))
    return exp


def _plot(raw: dict[str, Any], out_dir: Path) -> str:
    plt = pyplot()

    trials = raw["trials"]
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 3.8), sharey=False)
    markers = {"novice": "o", "gaussian": "s", "linear": "^"}
    colours = {"novice": "tab:blue", "gaussian": "tab:orange", "linear": "tab:green"}
    distances = list(raw["distances_mm"])
    styles = {d: ls for d, ls in zip(distances, ("-", "--", ":"))}
    for ax, operation in zip(axes, OPERATIONS):
        for method in METHODS:
            for distance in distances:
                rows = sorted((t for t in trials if t["operation"] == operation and t["method"] == method
                               and t["distance"] == distance and t.get("after")), key=lambda t: t["before"]["true_deg"])
                if not rows:
                    continue
                ax.plot([t["before"]["true_deg"] for t in rows], [t["after"]["true_deg"] for t in rows],
                        marker=markers[method], linestyle=styles[distance], color=colours[method], alpha=0.85,
                        label=f"{method}, {distance}")
        ax.axhline(0.0, color="k", linewidth=0.6)
        ax.set_xlabel("start error (deg, rig truth)")
        ax.set_ylabel("error after one turn (deg, rig truth)")
        ax.set_title("centering: bearing" if operation == "centering" else "paralleling: heading off square")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=6, ncol=2)
    fig.suptitle("One turn from each start heading (line style: near -, mid --, far :)")
    return save(fig, out_dir, "turning.png")


if __name__ == "__main__":
    raise SystemExit(main())
