"""Vision noise floor: how far the gripper's grasp point G and the target T wander between
looks at a still scene, and where vision puts them against the rig's truth, in the images'
pixels and, through the rig's camera models, in millimetres at the gripper.

Run ``python -m bench.noise_floor [--quick] [--looks N] [--out DIR]``. Figures are measured
and printed, nothing is asserted. ``DIR/noise_floor.json`` holds the raw measurements.

How it is measured
------------------
* ``bench.reaching.Session``: the standard scene, the robot docked 950 mm from the table,
  time scale 10, the real drivers and ``noviced.vision`` with its defaults, every realism
  effect on (image noise, lighting, JPEG, distractors, cameras on their own clock).
* Placements: ``bench.reaching.find_placements``'s regions (the target wholly on the table,
  seen by both cameras, its true grasp posture inside the controller's bounds). At each, the
  target is put there and the arm, gripper open, is moved to the true posture that holds the
  grasp point ``HOVER_MM`` above the target's centre (``simrig.kinematics.grasp_posture``):
  where an adjusting loop ends, with both pads and the target in view.
* Then ``looks`` stereo pairs, each exposed after the previous one was taken (so no frame
  counts twice), each through ``Vision.stereo``; nothing moves. Per placement and image:
  - spread: the standard deviation of G and of T over the looks (u and v, px), and of the
    reaching error (paper eq. 1, the mean of both images' G-T distances) that adjusting
    compares with its threshold;
  - bias: the mean of G (and of T) against the rig's true image point of the grasp point (the
    middle of the finger pads) and of the target's centre.
* Millimetres: each look's G (and T) triangulated through the rig's two camera models
  (``bench.stereo.triangulate``: the midpoint of the two rays' closest approach, in the
  platform's frame). The spread in mm is the RMS distance of those points from their mean;
  the bias in mm is the distance between the mean look's point and the true image points'.
  The controller knows none of this geometry; the bench uses it to judge.
* Looks where a feature is absent are counted (``absent``), never filled in.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.reaching import REGIONS, SIDES, Session, find_placements
from bench.stereo import triangulate
from noviced.skills import reaching_error
from simrig.kinematics import grasp_posture, world_to_arm

if TYPE_CHECKING:
    from bench.results import Experiment

HOVER_MM = 30.0  # the grasp point above the target's centre: both pads and the target in view
QUICK_REGIONS = ("centre", "left", "bottom-right")
_T0 = time.monotonic()


def say(message: str) -> None:
    sys.stderr.write(f"[noise_floor {time.monotonic() - _T0:5.0f} s] {message}\n")
    sys.stderr.flush()


def _triangulated(cams: dict[str, Any], looks: np.ndarray) -> np.ndarray:
    """Each look (rows: left u, v, right u, v) triangulated in the platform's frame."""
    return np.stack([triangulate(cams, {"left": (row[0], row[1]), "right": (row[2], row[3])}) for row in looks])


def _spread_and_bias(looks: list[list[float]], truth: list[float], cams: dict[str, Any]) -> dict[str, Any]:
    """``looks``: [left u, v, right u, v] per look; ``truth``: the same for the true point;
    ``cams``: the two camera models (``bench.stereo.triangulate``'s)."""
    seen = np.asarray(looks, dtype=float)
    mean = seen.mean(axis=0)
    points = _triangulated(cams, seen)
    where, true_point = _triangulated(cams, np.stack([mean, np.asarray(truth, dtype=float)]))
    return {
        "looks": len(looks),
        "std_px": {side: [round(float(v), 3) for v in seen[:, 2 * k:2 * k + 2].std(axis=0, ddof=1)]
                   for k, side in enumerate(SIDES)},
        "bias_px": {side: [round(float(v), 3) for v in (mean - np.asarray(truth))[2 * k:2 * k + 2]]
                    for k, side in enumerate(SIDES)},
        "spread_mm": round(float(np.sqrt(((points - points.mean(axis=0)) ** 2).sum(axis=1).mean())), 3),
        "bias_mm": round(float(np.linalg.norm(where - true_point)), 3),
    }


def measure_placement(session: Session, place: tuple[float, float], looks: int) -> dict[str, Any]:
    rig, robot = session.rig, session.robot
    truth = session.place_target(place)
    centre = np.asarray(truth["target"]["position_mm"], dtype=float)
    hover = centre + np.array([0.0, 0.0, HOVER_MM])
    posture = grasp_posture(world_to_arm(hover, rig.base.true_pose(), rig.scene.arm), rig.scene.arm)
    robot.set_arm(posture[:3])
    session.shown()
    truth = rig.truth()
    images = truth["image"]
    true_g = [float(v) for side in SIDES for v in images[side]["gripper"]]
    true_t = [float(v) for side in SIDES for v in images[side]["target"]]
    grip_point = np.asarray(truth["arm"]["grasp_point_mm"], dtype=float)
    g_looks: list[list[float]] = []
    t_looks: list[list[float]] = []
    errors: list[float] = []
    absent: dict[str, int] = {}
    since = time.monotonic()
    for _ in range(looks):
        pair = session.cameras.grab(after=since)
        since = max(pair.left.capture_time, pair.right.capture_time)
        features = robot.vision.stereo(pair)
        g = [features.left.gripper, features.right.gripper]
        t = [features.left.target, features.right.target]
        for name, points in (("gripper", g), ("target", t)):
            if any(p is None for p in points):
                absent[name] = absent.get(name, 0) + 1
        if all(p is not None for p in g):
            g_looks.append([float(v) for p in g for v in p])  # type: ignore[union-attr]
        if all(p is not None for p in t):
            t_looks.append([float(v) for p in t for v in p])  # type: ignore[union-attr]
        if all(p is not None for p in g + t):
            errors.append(reaching_error(g_looks[-1], t_looks[-1]))
    out: dict[str, Any] = {
        "table_mm": list(place), "hover_mm": HOVER_MM, "posture_deg": [round(float(j), 2) for j in posture[:3]],
        "looks": looks, "absent": absent,
        "true_error_px": round(reaching_error(true_g, true_t), 3),
        "distance_true_mm": round(float(np.linalg.norm(grip_point - centre)), 2),
    }
    cams = session.rig.world.cameras
    if len(g_looks) >= 2:
        out["gripper"] = _spread_and_bias(g_looks, true_g, cams)
    if len(t_looks) >= 2:
        out["target"] = _spread_and_bias(t_looks, true_t, cams)
    if len(errors) >= 2:
        out["error_px"] = {"mean": round(float(np.mean(errors)), 3), "std": round(float(np.std(errors, ddof=1)), 3)}
    return out


def summary_of(raw: dict[str, Any]) -> dict[str, Any]:
    """Means over the placements that measured each figure, with how many did."""
    rows = list(raw["placements"].values())

    def mean_of(path: tuple[str, str]) -> dict[str, Any]:
        values = [r[path[0]][path[1]] for r in rows if path[0] in r]
        return {"mean": round(float(np.mean(values)), 3) if values else None, "n": len(values)}

    error_std = [r["error_px"]["std"] for r in rows if "error_px" in r]
    return {
        "gripper_spread_mm": mean_of(("gripper", "spread_mm")),
        "gripper_bias_mm": mean_of(("gripper", "bias_mm")),
        "target_spread_mm": mean_of(("target", "spread_mm")),
        "target_bias_mm": mean_of(("target", "bias_mm")),
        "error_std_px": {"mean": round(float(np.mean(error_std)), 3) if error_std else None, "n": len(error_std)},
        "placements": len(rows),
        "looks_per_placement": raw["looks"],
    }


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view: each figure over the placements that measured it."""
    from bench.results import Experiment

    exp = Experiment("noise_floor", "Vision noise floor: G and T on a still scene", "issue 13 (no paper figure)", [])
    rows = list(raw["placements"].values())
    exp.basis = (f"1 scene (the standard one, robot docked), {len(rows)} placements x {raw['looks']} looks; "
                 "no seed: the rig's image noise is its own")
    exp.over = f"{len(rows)} placements x {raw['looks']} looks"
    seeds: list[int] = []
    for name, label in (("gripper", "G, the grasp point"), ("target", "T, the target's centre")):
        measured = [r[name] for r in rows if name in r]
        exp.add(f"{label}: spread between looks, by stereo", [m["spread_mm"] for m in measured], "mm", seeds=seeds,
                headline=name == "gripper", over=f"{len(measured)} of {len(rows)} placements x {raw['looks']} looks")
        exp.add(f"{label}: vision's mean against the true point, by stereo", [m["bias_mm"] for m in measured], "mm",
                seeds=seeds, headline=name == "gripper",
                over=f"{len(measured)} of {len(rows)} placements x {raw['looks']} looks")
    errors = [r["error_px"]["std"] for r in rows if "error_px" in r]
    exp.add("reaching error (paper eq. 1) between looks, standard deviation", errors, "this rig's px", seeds=seeds)
    hidden = sum(1 for r in rows if "gripper" not in r)
    exp.notes.append(
        f"The arm holds the grasp point {raw['hover_mm']:.0f} mm above the target's centre, gripper open, as an "
        f"adjusting loop ends; nothing moves between looks. Millimetres through the rig's camera models (the "
        f"controller knows none of them): each look's point triangulated (bench.stereo.triangulate). G was "
        f"hidden from one camera (one pad behind the other) at {hidden} of {len(rows)} "
        f"placements, all with the rotor turned; those have no G figures.")
    return exp


def run(out_dir: Path, regions: tuple[str, ...], looks: int) -> dict[str, Any]:
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        session = Session(Path(tmp))
        try:
            placements = find_placements(session.rig, session.robot, regions)
            measured = {}
            for region, placement in placements.items():
                place = (float(placement["table_mm"][0]), float(placement["table_mm"][1]))
                measured[region] = measure_placement(session, place, looks)
                row = measured[region]
                say(f"{region:>13}: G spread {row.get('gripper', {}).get('spread_mm', math.nan):.2f} mm, "
                    f"bias {row.get('gripper', {}).get('bias_mm', math.nan):.2f} mm; "
                    f"T spread {row.get('target', {}).get('spread_mm', math.nan):.2f} mm, "
                    f"bias {row.get('target', {}).get('bias_mm', math.nan):.2f} mm; "
                    f"error {row.get('error_px', {}).get('std', math.nan):.2f} px std; absent {row['absent']}")
            session.robot.park()
        finally:
            session.close()
    raw: dict[str, Any] = {"looks": looks, "regions": list(regions), "hover_mm": HOVER_MM, "placements": measured,
                           "wall_time_s": round(time.monotonic() - started, 1)}
    raw["summary"] = summary_of(raw)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "noise_floor.json"
    path.write_text(json.dumps(raw, indent=1))
    raw["_path"] = str(path)
    return raw


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.noise_floor", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help=f"regions {', '.join(QUICK_REGIONS)} only")
    parser.add_argument("--looks", type=int, default=30, help="looks per placement (default 30)")
    parser.add_argument("--out", type=Path, default=Path("bench/out"), help="where noise_floor.json goes")
    args = parser.parse_args(argv)
    if args.looks < 2:
        parser.error("--looks must be at least 2")
    raw = run(args.out, QUICK_REGIONS if args.quick else tuple(REGIONS), args.looks)
    summary = raw["summary"]
    say(f"\nnoise floor over {summary['placements']} placements x {summary['looks_per_placement']} looks:")
    for name, value in summary.items():
        if isinstance(value, dict):
            say(f"  {name}: {value['mean']} (n={value['n']})")
    say(f"JSON: {raw['_path']}   wall time {raw['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
