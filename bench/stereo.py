"""Stereo sensitivity (paper appendix, experiment 8): how far the triangulated target moves
when its image position is off by one pixel in one or both cameras, at the paper's geometry
(Θl = Θr = 73.6°, 600 mm baseline), computed from the rig's own camera model.

Run ``python -m bench.stereo [--quick] [--out DIR]`` (quick and full are the same: a few
seconds, no PyBullet). Writes ``DIR/stereo.json`` and prints the table beside the paper's.

How it is computed
------------------
* The cameras are ``simrig.camera_model.CameraModel`` objects built from the scene's
  ``CameraBuild`` exactly as ``simrig.world.World`` builds them (``Scene()``: baseline,
  vergence, mount height, 18° down tilt, focal length from the 30° field of view over 256
  columns, radial distortion ``k1``), the platform at the origin facing +x. Nothing about
  the cameras is typed in here: every number comes from the model.
* Points: (1) the paper's point, where the two optical axes meet: on the centre line,
  1019.3 mm ahead of the baseline in the floor plane (the paper's z), and as low as the
  18° tilt puts it; it images at the principal point of both cameras. (2) The standard
  scene's target as the robot sees it docked (robot at x = 950 mm, target centre on the
  table), where NOVICE actually reaches. (3) A sweep of depths along the cyclopean axis
  (from the baseline's middle through the paper's point) for the plot.
* Each point is projected into both images with the model (``project``, distortion on),
  the chosen pixel error is added, and the point is triangulated back: each pixel is
  undistorted (fixed point of the model's radial law), turned into a ray from that camera's
  centre, and the estimate is the midpoint of the two rays' closest approach (rays offset
  in v need not meet). The error is the 3-D distance to the true point; its components
  are also given in the paper's frame: x across (positive to the right camera), z ahead
  of the baseline along the floor, and height.
* Signs follow the paper: a positive error in an image increases that camera's angle
  Θ to the baseline, i.e. turns its ray outward (away from the other camera). For the rig's
  cameras that is u - 1 in the left image and u + 1 in the right (found from the model by
  moving a point outward, not assumed). The v cases (not in the paper) add one row down.
* Beside them: the paper's own formulas (appendix eqs. 3, 6, 7) recomputed with its
  0.1176°/px, and the same planar formulas with the rig's angle per pixel at the image
  centre (atan(1/f) turned into the floor plane through the tilt), to separate what the
  planar model leaves out (tilt, the height of the rays) from the per-pixel angle.

JSON (``"schema": 1``): ``cases`` (name, paper_pixels [left, right] or null, du/dv per
side in px), ``points`` {name: {position_mm (platform frame), paper_frame_mm {x, z, height},
image_px {left, right}, results: [{case, estimate_paper_frame_mm {x, z, height},
error_mm, error_floor_mm, error_x_mm, error_z_mm, error_height_mm}]}}, ``sweep`` [{depth_mm,
results: [...]}], ``paper_table`` [{left, right, x_mm, z_mm, error_mm}], ``planar``
{paper_deg_per_px, rig_deg_per_px, rows: [{left, right, x_mm, z_mm, error_mm} per model]},
``cameras`` (the model's numbers used), ``units``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.plots import pyplot, save
from simrig.camera_model import CameraModel
from simrig.scene import Scene

if TYPE_CHECKING:
    from bench.results import Experiment

SIDES = ("left", "right")
# The paper's appendix table: (left px, right px) -> target x, z and position error (mm).
PAPER_TABLE = (
    {"left": 0, "right": 0, "x_mm": 0.0, "z_mm": 1019.3, "error_mm": 0.0},
    {"left": 1, "right": 0, "x_mm": 1.1, "z_mm": 1023.2, "error_mm": 4.0},
    {"left": 1, "right": 1, "x_mm": 0.0, "z_mm": 1027.1, "error_mm": 7.7},
    {"left": 1, "right": -1, "x_mm": 2.3, "z_mm": 1019.3, "error_mm": 2.3},
    {"left": -1, "right": -1, "x_mm": 0.0, "z_mm": 1011.7, "error_mm": 7.6},
)
PAPER_DEG_PER_PX = 0.1176  # "30°/256 = 0.1176°" (the quotient is 0.1172; the paper's figure is used)
PAPER_THETA_DEG = 73.6
PAPER_BASELINE_MM = 600.0
DOCKED_X_MM = 950.0  # the robot docked at the standard table (bench.reaching, test_controller_hil)
SWEEP_DEPTHS_MM = tuple(range(500, 1801, 50))
# Extra cases beyond the paper's: one row (v) off, and the paper's u cases in the other image.
EXTRA_CASES = (
    ("left +0, right +1 (u)", None, {"left": (0, 0), "right": (1, 0)}),
    ("left +1 px v", None, {"left": (0, 1), "right": (0, 0)}),
    ("both +1 px v", None, {"left": (0, 1), "right": (0, 1)}),
    ("left +1 v, right -1 v", None, {"left": (0, 1), "right": (0, -1)}),
    ("left +1 u and +1 v", None, {"left": (1, 1), "right": (0, 0)}),
)


def cameras(scene: Scene) -> dict[str, CameraModel]:
    """The rig's two camera models, as ``simrig.world.World`` builds them."""
    return {side: CameraModel(scene.cameras, side, distortion=scene.realism.lens_distortion) for side in SIDES}


POSE = (0.0, 0.0, 0.0)  # platform at the origin facing +x: the platform frame is the world frame


def ray(cam: CameraModel, uv: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(origin, unit direction) in the world of the ray through pixel ``uv`` (undistorted)."""
    cx, cy = cam.principal_point
    xd, yd = (uv[0] - cx) / cam.focal_px, (uv[1] - cy) / cam.focal_px
    xu, yu = xd, yd
    for _ in range(50):  # fixed point of x_u = x_d / (1 + k1 r_u^2), as the model's remap
        scale = 1.0 + cam.k1 * (xu * xu + yu * yu)
        xu, yu = xd / scale, yd / scale
    position, rotation = cam.pose_world(POSE)
    direction = rotation @ np.array([xu, yu, 1.0])
    return position, direction / np.linalg.norm(direction)


def triangulate(cams: dict[str, CameraModel], uv: dict[str, tuple[float, float]]) -> np.ndarray:
    """Midpoint of the closest approach of the two rays."""
    (p1, d1), (p2, d2) = ray(cams["left"], uv["left"]), ray(cams["right"], uv["right"])
    w = p1 - p2
    a, b, c, d, e = d1 @ d1, d1 @ d2, d2 @ d2, d1 @ w, d2 @ w
    den = a * c - b * b
    s, t = (b * e - c * d) / den, (a * e - b * d) / den
    return (p1 + s * d1 + p2 + t * d2) / 2.0


def _project(cam: CameraModel, point: np.ndarray) -> tuple[float, float]:
    uv = cam.project(point, POSE)
    if uv is None:
        raise ValueError(f"point {point.tolist()} is behind the camera")
    return uv


def outward_sign(cams: dict[str, CameraModel], point: np.ndarray) -> dict[str, int]:
    """Per camera, the sign of du that turns its ray outward (the paper's positive error):
    found by moving the point a little away from the other camera and projecting it."""
    signs = {}
    for side, away in (("left", 1.0), ("right", -1.0)):  # platform y: left camera at +y
        cam = cams[side]
        u0 = _project(cam, point)[0]
        u1 = _project(cam, point + np.array([0.0, away * 5.0, 0.0]))[0]
        signs[side] = 1 if u1 > u0 else -1
    return signs


def cases(signs: dict[str, int]) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for row in PAPER_TABLE:
        lpx, rpx = row["left"], row["right"]
        out.append({"name": f"left {lpx:+d}, right {rpx:+d} (u)", "paper_pixels": [lpx, rpx],
                    "du": {"left": lpx * signs["left"], "right": rpx * signs["right"]}, "dv": {"left": 0, "right": 0}})
    for name, paper, shift in EXTRA_CASES:
        out.append({"name": name, "paper_pixels": paper,
                    "du": {s: shift[s][0] * signs[s] for s in SIDES}, "dv": {s: shift[s][1] for s in SIDES}})
    return out


def paper_frame(point: np.ndarray, scene: Scene) -> dict[str, float]:
    """The appendix's frame: x across (+ towards the right camera), z ahead of the baseline."""
    return {"x": float(-point[1]), "z": float(point[0] - scene.cameras.baseline_x_mm), "height": float(point[2])}


def evaluate(cams: dict[str, CameraModel], point: np.ndarray, scene: Scene,
             the_cases: list[dict[str, Any]]) -> dict[str, Any]:
    projected = {side: cams[side].project(point, POSE) for side in SIDES}
    uv = {side: p for side, p in projected.items() if cams[side].in_image(p)}
    if len(uv) != len(projected):
        raise ValueError(f"point {point.tolist()} is not seen by both cameras: {projected}")
    truth = paper_frame(point, scene)
    results = []
    for case in the_cases:
        shifted = {s: (uv[s][0] + case["du"][s], uv[s][1] + case["dv"][s]) for s in SIDES}
        estimate = paper_frame(triangulate(cams, shifted), scene)
        dx, dz, dh = (estimate[k] - truth[k] for k in ("x", "z", "height"))
        results.append({"case": case["name"], "estimate_paper_frame_mm": estimate,
                        "error_mm": math.sqrt(dx * dx + dz * dz + dh * dh), "error_floor_mm": math.hypot(dx, dz),
                        "error_x_mm": dx, "error_z_mm": dz, "error_height_mm": dh})
    return {"position_mm": point.tolist(), "paper_frame_mm": truth,
            "image_px": {s: [float(uv[s][0]), float(uv[s][1])] for s in SIDES}, "results": results}


def axes_meeting_point(cams: dict[str, CameraModel]) -> np.ndarray:
    """Where the two optical axes meet (closest approach): the principal points' triangulation."""
    return triangulate(cams, {s: cams[s].principal_point for s in SIDES})


def planar(theta_deg: float, baseline_mm: float, deg_per_px: float) -> list[dict[str, float]]:
    """The appendix's eqs. (3), (6), (7) for the paper's pixel cases."""

    def pos(tl: float, tr: float) -> tuple[float, float]:
        tl, tr = math.radians(tl), math.radians(tr)
        x = baseline_mm / 2 * (math.tan(tr) - math.tan(tl)) / (math.tan(tr) + math.tan(tl))
        z = baseline_mm / (1 / math.tan(tr) + 1 / math.tan(tl))
        return x, z

    x0, z0 = pos(theta_deg, theta_deg)
    rows = []
    for row in PAPER_TABLE:
        x, z = pos(theta_deg + row["left"] * deg_per_px, theta_deg + row["right"] * deg_per_px)
        rows.append({"left": row["left"], "right": row["right"], "x_mm": x, "z_mm": z,
                     "error_mm": math.hypot(x - x0, z - z0)})
    return rows


def run(scene: Scene | None = None) -> dict[str, Any]:
    started = time.monotonic()
    scene = scene or Scene()
    cams = cameras(scene)
    meet = axes_meeting_point(cams)
    signs = outward_sign(cams, meet)
    the_cases = cases(signs)
    # The standard scene's target, the robot docked: in the platform frame.
    target = scene.target
    docked = np.array([target.x_mm - DOCKED_X_MM, target.y_mm, scene.table.height_mm + target.height_mm / 2])
    points = {"axes meet (paper's point)": evaluate(cams, meet, scene, the_cases),
              "docked target (standard scene)": evaluate(cams, docked, scene, the_cases)}
    # The sweep: along the cyclopean axis, from the baseline's middle through the meeting point.
    middle = np.mean([cams[s].position_platform_mm() for s in SIDES], axis=0)
    axis = meet - middle
    along = axis / math.hypot(axis[0], axis[1])  # per mm of floor-plane depth
    sweep = []
    for depth in SWEEP_DEPTHS_MM:
        point = middle + along * depth
        try:
            sweep.append({"depth_mm": float(depth), **evaluate(cams, point, scene, the_cases)})
        except ValueError:
            continue
    cam = cams["left"]
    tilt = math.radians(scene.cameras.tilt_down_deg)
    rig_deg_per_px = math.degrees(math.atan(1.0 / cam.focal_px))
    # One column at the principal point turns the ray about the camera's (tilted) y axis:
    # in the floor plane that is a larger angle, atan(tan(d) / cos(tilt)).
    rig_floor_deg_per_px = math.degrees(math.atan(math.tan(math.radians(rig_deg_per_px)) / math.cos(tilt)))
    meet_frame = paper_frame(meet, scene)
    rig_theta = math.degrees(math.atan2(meet_frame["z"], scene.cameras.baseline_mm / 2))
    return {
        "bench": "stereo", "schema": 1,
        "units": {"*_mm": "mm", "*_px": "pixels", "*_deg*": "degrees", "du/dv": "pixels added to the projection"},
        "cameras": {"baseline_mm": scene.cameras.baseline_mm, "vergence_deg": scene.cameras.vergence_deg,
                    "tilt_down_deg": scene.cameras.tilt_down_deg, "height_mm": scene.cameras.height_mm,
                    "hfov_deg": cam.hfov_deg, "width_px": cam.width, "height_px": cam.height,
                    "focal_px": cam.focal_px, "principal_point_px": list(cam.principal_point), "k1": cam.k1,
                    "deg_per_px_at_centre": rig_deg_per_px, "floor_deg_per_px_at_centre": rig_floor_deg_per_px,
                    "theta_deg_in_floor_plane": rig_theta,
                    "outward_du_sign": signs},
        "cases": the_cases,
        "points": points,
        "sweep": sweep,
        "paper_table": list(PAPER_TABLE),
        "planar": {"theta_deg": PAPER_THETA_DEG, "baseline_mm": PAPER_BASELINE_MM,
                   "paper_deg_per_px": PAPER_DEG_PER_PX, "rig_floor_deg_per_px": rig_floor_deg_per_px,
                   "paper_formula_paper_deg": planar(PAPER_THETA_DEG, PAPER_BASELINE_MM, PAPER_DEG_PER_PX),
                   "paper_formula_rig_deg": planar(PAPER_THETA_DEG, PAPER_BASELINE_MM, rig_floor_deg_per_px)},
        "wall_time_s": time.monotonic() - started,
    }


def print_table(out: dict[str, Any]) -> None:
    cam = out["cameras"]
    print(f"bench.stereo: the rig's camera model (baseline {cam['baseline_mm']:g} mm, "
          f"vergence {cam['vergence_deg']:g}°, "
          f"tilt {cam['tilt_down_deg']:g}° down, f = {cam['focal_px']:.1f} px, k1 = {cam['k1']:g}; "
          f"{cam['deg_per_px_at_centre']:.4f}°/px at the centre, {cam['floor_deg_per_px_at_centre']:.4f}° in the "
          f"floor plane; the paper: {out['planar']['paper_deg_per_px']}°/px)")
    planar_paper = out["planar"]["paper_formula_paper_deg"]
    planar_rig = out["planar"]["paper_formula_rig_deg"]
    for name, point in out["points"].items():
        at_paper = name.startswith("axes meet")
        pf = point["paper_frame_mm"]
        print(f"\n{name}: x {pf['x']:.1f}, z {pf['z']:.1f} ahead of the baseline, height {pf['height']:.0f} mm; "
              f"images L ({point['image_px']['left'][0]:.1f}, {point['image_px']['left'][1]:.1f}) "
              f"R ({point['image_px']['right'][0]:.1f}, {point['image_px']['right'][1]:.1f}) px")
        print(f"  {'case':28s} {'x mm':>7s} {'z mm':>8s} {'dh mm':>6s} {'3-D err':>8s} {'floor err':>9s}"
              + (f"   {'paper: x':>8s} {'z':>7s} {'err':>5s}  {'eqs.':>5s} {'eqs.rig':>7s}" if at_paper else ""))
        for result, case in zip(point["results"], out["cases"]):
            e = result["estimate_paper_frame_mm"]
            line = (f"  {result['case']:28s} {e['x']:7.1f} {e['z']:8.1f} {result['error_height_mm']:6.1f} "
                    f"{result['error_mm']:8.2f} {result['error_floor_mm']:9.2f}")
            if at_paper and case["paper_pixels"] is not None:
                lpx, rpx = case["paper_pixels"]
                paper = next(p for p in out["paper_table"] if p["left"] == lpx and p["right"] == rpx)
                eq = next(p for p in planar_paper if p["left"] == lpx and p["right"] == rpx)
                eq_rig = next(p for p in planar_rig if p["left"] == lpx and p["right"] == rpx)
                line += (f"   {paper['x_mm']:8.1f} {paper['z_mm']:7.1f} {paper['error_mm']:5.1f}  "
                         f"{eq['error_mm']:5.2f} {eq_rig['error_mm']:7.2f}")
            print(line)
    print("\n(paper: its appendix table; eqs.: its eqs. 3, 6, 7 recomputed with 0.1176°/px; eqs.rig: the same with "
          "the rig's floor-plane angle per pixel. x is signed here, the paper prints its magnitude. dh: height error, "
          "which the paper's planar model leaves out.)")
    print(f"wall time {out['wall_time_s']:.2f} s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.stereo", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the same as full (seconds)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out")
    parser.add_argument("--data-dir", type=Path, help="ignored: no networks are needed")
    args = parser.parse_args(argv)
    out = run()
    out["quick"] = bool(args.quick)
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "stereo.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    print_table(out)
    print(f"written: {path}")
    return 0


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view: per paper case the rig's 3-D error at the paper's point beside the
    paper's table; the docked target; one plot of error against depth."""
    from bench.results import Experiment

    exp = Experiment("stereo", "Stereo sensitivity: position error from one pixel of image error",
                     "Appendix (eqs. 1-7 and its table)", [])
    exp.basis = "no seed (computed from the rig's camera model): no trials, so no spread"
    exp.over = "computed (no trials)"
    paper_point = raw["points"]["axes meet (paper's point)"]
    docked = raw["points"]["docked target (standard scene)"]
    by_case = {c["name"]: c for c in raw["cases"]}
    for result in paper_point["results"]:
        case = by_case[result["case"]]
        if case["paper_pixels"] is None or case["paper_pixels"] == [0, 0]:
            continue
        lpx, rpx = case["paper_pixels"]
        paper = next(p for p in raw["paper_table"] if p["left"] == lpx and p["right"] == rpx)
        exp.add(f"{result['case']} at the paper's point: 3-D error", [result["error_mm"]], "mm", seeds=[],
                paper=paper["error_mm"], headline=(lpx, rpx) in ((1, 0), (1, 1)))
        exp.add(f"{result['case']} at the paper's point: floor-plane error (eq. 7)", [result["error_floor_mm"]], "mm",
                seeds=[], paper=paper["error_mm"])
        exp.add(f"{result['case']} at the paper's point: estimated z", [paper_point["paper_frame_mm"]["z"]
                                                                       + result["error_z_mm"]], "mm", seeds=[],
                paper=paper["z_mm"])
        eq = next(p for p in raw["planar"]["paper_formula_paper_deg"] if p["left"] == lpx and p["right"] == rpx)
        exp.add(f"{result['case']} at the paper's point: 3-D error", [eq["error_mm"]], "mm", seeds=[],
                method="paper eqs. 3, 6, 7 recomputed", paper=paper["error_mm"])
    for result in paper_point["results"]:
        if by_case[result["case"]]["paper_pixels"] is None:
            exp.add(f"{result['case']} at the paper's point: 3-D error", [result["error_mm"]], "mm", seeds=[])
    for result in docked["results"]:
        if by_case[result["case"]]["paper_pixels"] == [0, 0]:
            continue
        exp.add(f"{result['case']} at the docked target: 3-D error", [result["error_mm"]], "mm", seeds=[])
    cam = raw["cameras"]
    exp.add("angle per pixel at the image centre, in the floor plane", [cam["floor_deg_per_px_at_centre"]], "deg",
            seeds=[], paper=raw["planar"]["paper_deg_per_px"])
    meet = paper_point["paper_frame_mm"]
    exp.notes.append(
        f"Computed, not measured on a run: the rig's camera model (simrig.camera_model, built as the world builds it) "
        f"projects the point, one pixel is added, and the point is triangulated back (midpoint of the two rays). "
        f"The paper's point is where the optical axes meet: z = {meet['z']:.1f} mm ahead of the baseline, "
        f"{meet['height']:.0f} mm high (the rig's cameras look 18° down, the paper's model is planar).")
    exp.notes.append(
        f"The rig's column is {cam['deg_per_px_at_centre']:.4f}° at the centre "
        f"({cam['floor_deg_per_px_at_centre']:.4f}° "
        f"in the floor plane through the tilt) against the paper's 0.1176° (30°/256 is 0.1172°); the tilt also makes a "
        f"depth error a height error, so the 3-D error exceeds the floor-plane one.")
    exp.notes.append("The paper's table truncates: its eqs. give 7.78 and 7.67 mm where it prints 7.7 and 7.6; "
                     "its x is a magnitude (eq. 3 gives -1.14 mm for left +1). The docked target is the standard "
                     "scene's, robot at x = 950 mm, about 730 mm ahead of the baseline: nearer than the paper's point, "
                     "so smaller errors.")
    one = next((r for r in docked["results"] if r["case"].startswith("left +1, right +0")), None)
    if one is not None:
        both_ways = next(r["error_mm"] for r in docked["results"] if r["case"].startswith("left +1, right +1"))
        exp.notes.append(f"At the docked target one column off in one image moves the estimate "
                         f"{one['error_mm']:.1f} mm "
                         f"(both images the same way: "
                         f"{both_ways:.1f}"
                         " mm); the paper (5.3.4) puts its own single-pixel error on the order of its reaching errors.")
    exp.plots.append(_plot(raw, out_dir))
    return exp


def _plot(raw: dict[str, Any], out_dir: Path) -> str:
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    depths = [s["depth_mm"] for s in raw["sweep"]]
    wanted = [c["name"] for c in raw["cases"] if c["paper_pixels"] not in (None, [0, 0])]
    wanted += [c["name"] for c in raw["cases"] if c["paper_pixels"] is None and "v" in c["name"].split()[-1]][:1]
    for name in wanted:
        errors = [next(r["error_mm"] for r in s["results"] if r["case"] == name) for s in raw["sweep"]]
        ax.plot(depths, errors, label=name)
    meet_z = raw["points"]["axes meet (paper's point)"]["paper_frame_mm"]["z"]
    for row in raw["paper_table"]:
        if row["left"] or row["right"]:
            ax.plot([meet_z], [row["error_mm"]], "ks", markersize=4)
    ax.plot([], [], "ks", markersize=4, label="paper's table (1019 mm)")
    docked_z = raw["points"]["docked target (standard scene)"]["paper_frame_mm"]["z"]
    ax.axvline(docked_z, color="grey", linestyle=":", label="docked target")
    ax.set_xlabel("target depth ahead of the baseline (mm)")
    ax.set_ylabel("3-D position error (mm)")
    ax.set_title("One pixel of image error, rig camera model")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return save(fig, out_dir, "stereo.png")


if __name__ == "__main__":
    raise SystemExit(main())
