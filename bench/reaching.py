"""Reaching bench: first-attempt reaching error on the rig after 8/22/63/143 training samples,
by target region in image space (the paper's Table 1 and Figure 6), beside the calibrated
inverse-perspective + inverse-kinematics reacher (the "usual alternative", paper 5.3.1).

Run ``python -m bench.reaching [--quick] [--seeds N] [--out DIR]``. Figures are measured
and printed, nothing is asserted; the issue's target is at most half the paper's row
means (21.7/16.3/12.6/11.7 px, i.e. 10.9/8.2/6.3/5.9 px).

How it is measured
------------------
* One rig (``simrig.rig.Rig``, time scale 10 as in the HIL tests) with the standard scene,
  the robot docked 950 mm from the origin facing the table (as ``test_controller_hil``'s
  ``_standard_docked_scene``), reached through the real drivers (opened by the backend
  registry from the rig's device sections, ``noviced.robot.rig_sections``) and ``noviced.vision``;
  nothing the robot does reads the rig's ground truth, the bench does to judge it and to place targets.
* Training, per seed: one sweep of 143 postures with ``noviced.training.train_reaching``
  (shoulder and elbow on a Halton sequence over the robot's configured bounds, rotor at
  random; a posture counts once both cameras see the gripper), made with the robot carried
  ``ControllerConfig.training_backoff_mm`` (500 mm) back from the docked pose with
  ``rig.move_robot``, as the controller sweeps away from the table (docked, the table top
  hides the gripper in much of the sweep), then carried back. To save time the smaller
  sets are nested prefixes of that one sweep: the first 8, 22 and 63 of its samples
  *in sweep-sequence order* (Halton index), which are the points ``train_reaching(n)``
  would visit on its own. (The sweep visits its points in a serpentine order to keep
  moves short, so the first n samples in *visiting* order would all lie in one band of
  shoulder angles; ordering by Halton index keeps every prefix spread over the ranges.)
  Each size gets a fresh reaching net as ``noviced.master.build_networks`` makes it (its fit,
  the robot's config bounds as output ranges, init seed 16 + seed) fed its prefix, then
  ``Network.train`` for ``TrainingPlan().train_steps["reaching"]`` steps (what the
  controller does after collecting).
* Placements: regions centre, left, right, top, bottom, top-left, bottom-right of image
  space, as the mean over the two images of the target's projection (column, row). The
  part of the table the arm can reach fills only the lower half of the images, so the
  regions are laid out on the bounding box of that part's image points (anchors at 15 /
  50 / 85 % of its width and height; top = farther away). Found by a search over table
  positions on a 10 mm grid with the rig's own camera models and true platform pose (what
  ``rig.truth()["image"]`` projects): both images see the target 16 px inside the border,
  the target sits wholly on the table, and the true grasp posture (``simrig.kinematics``)
  lies inside the controller's joint bounds by ``ControllerConfig.reach_margin_deg`` and
  within the arm's limits. Each region takes the candidate nearest its anchor; the
  placement, its anchor and the true image points after placing are in the output.
* Each reach: arm parked, gripper open, target put at the placement with ``rig.move_target``,
  then the bench waits until the cameras have delivered a frame exposed after the move
  (a hand-made change has no completion a host could wait for), then one
  ``Skills(robot, nets, learn=False).reach()``. The target is put back before every reach, since a reach can nudge it.
  - px (vision): the reach's own ``error_px`` (``reaching_error``: paper eq. 1 in each
    image, mean of both; gripper pads' centroid after the reach against the target's
    centroid before it).
  - px (true): the same from the rig's true image points (grasp point vs target centre).
  - mm: ``rig.truth()`` grasp point (middle of the finger pads) after the reach to the
    target's centre as it stood before the reach (the fingers can push it).
  Unmeasurable reaches are counted, never dropped: "target out of reach" (the network's
  posture leaves its bounds; no motion, so neither px nor mm), "gripper not seen after
  reaching" (a pad hidden from a camera; no vision px, mm and true px still measured),
  "target not seen in both images", device errors.
* Pixels and millimetres: here one pixel of reaching error is roughly 3 mm at the target
  (the paper's note under Table 1 has 15 px for about 10 mm), so the px columns are not
  the paper's physical accuracy; the mm table is the physical comparison.
* The calibrated baseline (``bench.baselines.CalibratedReacher`` with
  ``simrig.calibration.calibration_of(scene)``, the rig's exact build) reaches the same
  placements the same way, once per seed.

Output: tables on stdout (rows: training-set sizes and the baseline; columns: regions and
the mean over regions; cells are means over seeds of the measured reaches), the paper's
Table 1 beside them, progress lines on stderr, and ``DIR/reaching.json`` (default
``bench/out/``). JSON schema (``"schema": 1``); every figure's key names its unit, as the
file's ``units`` table says: ``px_vision`` / ``px_true`` / ``*_px`` pixels, ``mm`` / ``*_mm``
millimetres, ``*_s`` seconds, ``*_deg`` degrees; ``n``, ``attempts``, ``unmeasured_*``,
``refused`` are counts of reaches:

  bench, schema, units, quick, started_utc, wall_time_s, seeds [int], sizes [int], regions [str],
  train_steps, prefixes: {nested: true, order: "halton index", note},
  rig: {time_scale, robot_pose: {x_mm, y_mm, heading_deg}, scene},
  placements: {region: {table_mm: [x, y], anchor_px: [col, row], mean_image_px: [col, row],
               offset_px, image_px: {left: [col, row], right: [col, row]},
               true_joints_deg: [rotor, shoulder, elbow]}},
  training: [{seed, collected, motions, looks, rejected: {why: n}, sweep_s, prefix_order,
              nets: {size: {samples_kept, train_s}}} or {seed, error} if the sweep failed],
  trials: [{seed, method: "network" | "calibrated", size: int | null, region, ok, reason,
            px_vision, px_true, mm, target_displaced_mm, joints_deg,
            target_image_px: {left, right} (rig truth, before the reach)}]   (null where not measurable),
  summary: {method_key: {region | "mean": {px_vision: {mean, n}, px_true: {mean, n},
            mm: {mean, n}, attempts, unmeasured_px_vision, unmeasured_mm, refused}}}
            where method_key is the size as a string or "calibrated"; "mean" is the mean of
            the region means (regions with no measurement left out, and counted),
  unmeasurable: {total_px_vision, total_mm, by_reason: {reason: n}},
  paper_table_1_px: {size: {region: px, "mean": px}}, target_px: {size: half the paper's mean}.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if __package__ in (None, ""):  # run as a script: make the repository importable
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np

from bench.baselines import CalibratedReacher, Calibration
from bench.common import acknowledge_stop, take_collisions
from bench.plots import pyplot, save
from drivers import DriverError, registry
from noviced.master import TrainingPlan, build_networks
from noviced.nets import Network, TrainingSet
from noviced.robot import ControllerConfig, Robot, rig_sections
from noviced.skills import Skills, raised, reaching_error
from noviced.training import TrainingError, halton, train_reaching
from noviced.vision import Vision
from simrig.calibration import calibration_of
from simrig.kinematics import Unreachable, grasp_posture, world_to_arm
from simrig.rig import Rig
from simrig.scene import Scene

if TYPE_CHECKING:
    from bench.results import Experiment

SIZES = (8, 22, 63, 143)
REGIONS = ("centre", "left", "right", "top", "bottom", "top-left", "bottom-right")
QUICK_REGIONS = REGIONS[:5]  # --quick: centre, left, right, top, bottom (make bench-quick under 10 min)
# Anchor of each region as fractions (column, row) of the reachable area's box in image space.
ANCHORS = {"centre": (0.5, 0.5), "left": (0.15, 0.5), "right": (0.85, 0.5), "top": (0.5, 0.15),
           "bottom": (0.5, 0.85), "top-left": (0.15, 0.15), "bottom-right": (0.85, 0.85)}
PAPER_TABLE_1 = {  # px; paper Table 1 (regions in the same order) and its row means
    8: (16, 11, 30, 29, 12, 35, 19, 21.7),
    22: (11, 27, 18, 8, 11, 22, 17, 16.3),
    63: (5, 16, 17, 16, 9, 10, 15, 12.6),
    143: (20, 3, 8, 17, 8, 10, 16, 11.7),
}
DOCKED_X_MM = 950.0
TIME_SCALE = 10.0
GRID_MM = 10.0
IMAGE_MARGIN_PX = 16.0
TABLE_MARGIN_MM = 20.0  # target rim to table edge
SIDES = ("left", "right")
OUT_OF_REACH = "target out of reach"
GRIPPER_HIDDEN = "gripper not seen after reaching"

_T0 = time.monotonic()


def say(message: str) -> None:
    sys.stderr.write(f"[reaching {time.monotonic() - _T0:6.0f} s] {message}\n")
    sys.stderr.flush()


# -- placements -------------------------------------------------------------------------------

def find_placements(rig: Rig, robot: Robot, regions: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """Table positions whose image projections fall in each region (see the module doc)."""
    scene, cfg = rig.scene, robot.config
    table, target = scene.table, scene.target
    pose = rig.base.true_pose()
    cams = rig.world.cameras
    z = table.height_mm + target.height_mm / 2
    yaw = math.radians(table.yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    inset = target.radius_mm + TABLE_MARGIN_MM
    margin = cfg.reach_margin_deg
    bounds = [(lo + margin, hi - margin) for lo, hi in cfg.bounds()]
    candidates = []
    for u in np.arange(-table.depth_mm / 2 + inset, table.depth_mm / 2 - inset + 1e-9, GRID_MM):
        for v in np.arange(-table.length_mm / 2 + inset, table.length_mm / 2 - inset + 1e-9, GRID_MM):
            x, y = table.x_mm + c * u - s * v, table.y_mm + s * u + c * v
            centre = np.array([x, y, z])
            uv = [p for side in SIDES
                  if cams[side].in_image(p := cams[side].project(centre, pose), margin=IMAGE_MARGIN_PX)]
            if len(uv) != len(SIDES):
                continue
            try:
                joints = grasp_posture(world_to_arm(centre, pose, scene.arm), scene.arm)[:3]
            except Unreachable:
                continue
            if not all(lo <= j <= hi for j, (lo, hi) in zip(joints, bounds)) or not robot.posture_allowed(joints):
                continue
            mean = ((uv[0][0] + uv[1][0]) / 2, (uv[0][1] + uv[1][1]) / 2)
            candidates.append(((float(x), float(y)), mean, uv, joints))
    if not candidates:
        raise SystemExit("bench.reaching: no reachable table position is seen by both cameras")
    means = np.array([m for _, m, _, _ in candidates])
    lo, hi = means.min(axis=0), means.max(axis=0)
    say(f"placement search: {len(candidates)} reachable table positions; their mean image points span "
        f"columns {lo[0]:.0f}..{hi[0]:.0f}, rows {lo[1]:.0f}..{hi[1]:.0f}")
    placements = {}
    for region in regions:
        anchor = lo + np.array(ANCHORS[region]) * (hi - lo)
        distance = np.hypot(*(means - anchor).T)
        best = int(np.argmin(distance))
        place, mean, uv, joints = candidates[best]
        placements[region] = {
            "table_mm": [round(place[0], 1), round(place[1], 1)],
            "anchor_px": [round(float(v), 1) for v in anchor],
            "mean_image_px": [round(float(v), 1) for v in mean],
            "offset_px": round(float(distance[best]), 1),
            "image_px": {side: [round(float(p[0]), 1), round(float(p[1]), 1)] for side, p in zip(SIDES, uv)},
            "true_joints_deg": [round(float(j), 2) for j in joints],
        }
    return placements


# -- the session --------------------------------------------------------------------------------

class Session:
    """One rig, the real drivers and vision, the robot docked at the standard table."""

    def __init__(self, workdir: Path) -> None:
        scene = Scene()
        scene.robot.x_mm = DOCKED_X_MM  # as test_controller_hil's _standard_docked_scene
        self.rig = Rig(scene, time_scale=TIME_SCALE, workdir=workdir)
        self.opened: list[Any] = []
        try:
            sections = rig_sections(self.rig.info())
            self.base = registry.open_base(sections["base"])
            self.opened.append(self.base)
            self.arm = registry.open_arm(sections["arm"])
            self.opened.append(self.arm)
            self.cameras = registry.open_cameras(sections["cameras"])
            self.opened.append(self.cameras)
            self.arm.set_speed(100)
            self.robot = Robot(self.base, self.arm, self.cameras, Vision(), ControllerConfig())
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for device in reversed(self.opened):
            try:
                device.close()
            except Exception as exc:  # noqa: BLE001 - closing is best effort, the rig goes next
                say(f"closing {type(device).__name__}: {exc}")
        self.opened.clear()
        self.rig.close()

    def shown(self) -> None:
        """Wait until a frame of the scene as it is now has been published and delivered
        (newer rigs' ``move_target`` also waits for such a frame, this costs nothing then)."""
        now = self.rig.clock.now()
        self.rig.world.request_frame(now)
        if not self.rig.world.wait_published(now, timeout=10.0):
            say("warning: no fresh frame within 10 s of placing the target")
        time.sleep(0.1)

    def carry_robot(self, x_mm: float) -> None:
        """Carry the robot (arm parked) to ``x_mm`` on the table's centre line, facing it."""
        self.robot.park()
        self.rig.move_robot(x_mm, 0.0, 0.0)
        self.shown()

    def place_target(self, place: tuple[float, float]) -> dict[str, Any]:
        """Park, open, put the target at ``place``, wait for a fresh frame; the truth then."""
        self.robot.arm.open_gripper()
        try:
            self.robot.park()
        except DriverError as exc:
            # The way to the park posture met something (a run ended with the fingers low beside
            # the target): acknowledge, lift as a reach arrives (shoulder up, elbow down), park.
            if not acknowledge_stop(self.robot, exc):
                raise
            self.robot.set_arm(raised(self.robot.arm_joints3(), self.robot.config.raise_deg))
            self.robot.park()
        truth: dict[str, Any] = {}
        position: list[float] = []
        for _ in range(3):  # (always runs: the two names above are only for the type checker)
            self.rig.move_target(*place)
            self.shown()
            truth = self.rig.truth()
            position = truth["target"]["position_mm"]
            # (Contact with the table is not computed until the physics has stepped: position only.)
            if math.hypot(position[0] - place[0], position[1] - place[1]) < 2.0:
                return truth
        say(f"warning: the target does not stay at {place} (now {np.round(position, 1).tolist()})")
        return truth


# -- training -------------------------------------------------------------------------------

class _Recorder:
    """Stands in for the reaching network during the sweep: keeps every sample in order."""

    def __init__(self, net: Network) -> None:
        self.net = net
        self.samples: list[tuple[list[float], list[float]]] = []

    @property
    def training_set(self) -> TrainingSet:  # train_reaching only takes its len()
        return self.net.training_set

    def add(self, x: Any, y: Any, source: str = "", **options: Any) -> str:
        self.samples.append(([float(v) for v in x], [float(v) for v in y]))
        return self.net.add(x, y, source=source, **options)


def halton_order(samples: list[tuple[list[float], list[float]]], bounds: list[tuple[float, float]]) -> list[int] | None:
    """Each sample's index in the sweep's Halton sequence (from the commanded shoulder and elbow)."""
    (_, _), (s_lo, s_hi), (e_lo, e_hi) = bounds
    wanted = {(round(y[1], 6), round(y[2], 6)): k for k, (_, y) in enumerate(samples)}
    order: dict[int, int] = {}
    for i in range(1, 20000):
        key = (round(s_lo + (s_hi - s_lo) * halton(i, 2), 6), round(e_lo + (e_hi - e_lo) * halton(i, 3), 6))
        if key in wanted and wanted[key] not in order:
            order[wanted[key]] = i
            if len(order) == len(samples):
                break
    if len(order) != len(samples):
        return None
    return sorted(range(len(samples)), key=lambda k: order[k])


def train_seed(session: Session, seed: int, sizes: tuple[int, ...], steps: int) -> tuple[dict[int, Network], dict]:
    """Sweep away from the table (as the controller does), fit one fresh net per size, dock again."""
    robot = session.robot
    rng = np.random.default_rng(seed)
    session.carry_robot(DOCKED_X_MM - robot.config.training_backoff_mm)
    recorder = _Recorder(build_networks(robot, seed).reaching)
    biggest = max(sizes)
    t0 = time.monotonic()
    last = [0.0]

    def progress(_: str, done: int, wanted: int) -> None:
        if done == wanted or time.monotonic() - last[0] > 15.0:
            last[0] = time.monotonic()
            say(f"seed {seed}: sweep {done}/{wanted} postures seen")

    report = train_reaching(robot, recorder, biggest, rng, progress)  # type: ignore[arg-type]  # a recording stand-in
    sweep_s = time.monotonic() - t0
    robot.park()
    session.carry_robot(DOCKED_X_MM)
    order = halton_order(recorder.samples, robot.config.bounds())
    prefix_order = "halton index"
    if order is None:
        say(f"seed {seed}: warning: sweep samples not matched to the Halton sequence; prefixes in visiting order")
        order, prefix_order = list(range(len(recorder.samples))), "visiting order"
    info: dict[str, Any] = {"seed": seed, "collected": report.samples, "motions": report.motions,
                            "looks": report.looks, "rejected": dict(report.rejected), "skipped": dict(report.skipped),
                            "sweep_s": round(sweep_s, 1),
                            "prefix_order": prefix_order,
                            "nets": {}}
    nets = {}
    for size in sizes:
        net = build_networks(robot, seed).reaching  # as the controller makes it: its fit, seed + 16
        for k in order[:size]:
            x, y = recorder.samples[k]
            net.add(x, y, source="training")
        t1 = time.monotonic()
        net.train(steps, np.random.default_rng(1000 * seed + size))
        info["nets"][str(size)] = {"samples_kept": len(net.training_set), "train_s": round(time.monotonic() - t1, 1)}
        nets[size] = net
    say(f"seed {seed}: {report.samples} postures in {sweep_s:.0f} s ({report.motions} moves, "
        f"motions without a sample {dict(report.rejected)}, not tried {dict(report.skipped)}); nets trained {steps} "
        f"steps each")
    return nets, info


# -- reaching -------------------------------------------------------------------------------------

def reach_once(session: Session, skills: Skills, reacher: Any, place: tuple[float, float],
               adjust: bool = False) -> dict[str, Any]:
    """One reach at ``place`` with ``reacher`` as the reaching map, judged by rig truth; with
    ``adjust``, followed by ``Skills.adjust`` (the heuristic, the controller's threshold at the
    gripper) from where the reach left the arm, and judged after it (``adjust_*``: its steps,
    probe motions, outcome; ``px_vision`` is then its best error)."""
    before = session.place_target(place)
    skills.nets.reaching = reacher
    trial: dict[str, Any] = {"ok": False, "reason": "", "px_vision": None, "px_true": None, "mm": None,
                             "target_displaced_mm": None, "joints_deg": None,
                             "target_image_px": {side: before["image"][side]["target"] for side in SIDES}}
    take_collisions(session.rig)  # placing the target (parking) is not the reach's
    try:
        result = skills.reach()
    except DriverError as exc:
        trial["reason"] = f"device error: {exc}"
        if acknowledge_stop(session.robot, exc):
            trial["reason"] = f"collision stop: {exc}"
        trial["collisions"] = take_collisions(session.rig)
        return trial
    trial["collisions"] = take_collisions(session.rig)  # rig truth; the reach handles its own stops
    trial["ok"], trial["reason"] = result.ok, result.reason
    joints = result.data.get("joints_deg")
    trial["joints_deg"] = None if joints is None else [round(float(j), 2) for j in joints]
    if "error_px" in result.data:
        trial["px_vision"] = float(result.data["error_px"])
    if not result.ok and result.reason != GRIPPER_HIDDEN:
        return trial  # no motion made (out of reach, target unseen): nothing to measure
    if adjust:
        try:
            adjusted = skills.adjust(result.data["target_px"], seen=result.data.get("gripper_px"))
        except DriverError as exc:
            trial["ok"], trial["reason"] = False, f"device error while adjusting: {exc}"
            if acknowledge_stop(session.robot, exc):
                trial["reason"] = f"collision stop while adjusting: {exc}"
            trial["collisions"] += take_collisions(session.rig)
            return trial
        trial["collisions"] += take_collisions(session.rig)
        trial["ok"], trial["reason"] = adjusted.ok, adjusted.reason
        trial["adjust_steps"] = int(adjusted.data.get("steps", 0))
        trial["adjust_probes"] = int(adjusted.data.get("probes", 0))
        best = adjusted.data.get("best_error_px")
        trial["px_vision"] = None if best is None else float(best)
        joints = adjusted.data.get("joints_deg")
        trial["joints_deg"] = None if joints is None else [round(float(j), 2) for j in joints]
    truth = session.rig.truth()
    start = before["target"]["position_mm"]
    trial["mm"] = float(math.dist(truth["arm"]["grasp_point_mm"], start))
    trial["target_displaced_mm"] = float(math.dist(truth["target"]["position_mm"], start))
    image, was = truth["image"], before["image"]
    if all(image[side]["gripper"] is not None and was[side]["target"] is not None for side in SIDES):
        trial["px_true"] = float(reaching_error([*image["left"]["gripper"], *image["right"]["gripper"]],
                                                [*was["left"]["target"], *was["right"]["target"]]))
    return trial


def run(quick: bool, seeds: int, out_dir: Path, regions: tuple[str, ...], sizes: tuple[int, ...]) -> dict[str, Any]:
    started = time.monotonic()
    steps = TrainingPlan().train_steps["reaching"]
    out: dict[str, Any] = {
        "bench": "reaching", "schema": 1,
        "units": {"px_vision": "px, paper eq. 1 from noviced.vision's centroids, mean of both images",
                  "px_true": "px, paper eq. 1 from the rig's true image points, mean of both images",
                  "mm": "mm, rig ground truth, grasp point to target centre", "*_px": "px", "*_mm": "mm",
                  "*_s": "s (wall clock)", "*_deg": "deg", "n / attempts / unmeasured_* / refused": "reaches"},
        "quick": quick,
        "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "seeds": list(range(seeds)), "sizes": list(sizes), "regions": list(regions), "train_steps": steps,
        "prefixes": {"nested": True, "order": "halton index",
                     "note": f"one sweep of {max(sizes)} postures per seed; the size-n set is its first n samples "
                             "in sweep-sequence (Halton index) order, the points train_reaching(n) visits alone"},
    }
    with tempfile.TemporaryDirectory(prefix="bench-reaching-") as tmp:
        session = Session(Path(tmp) / "rig")
        try:
            x, y, heading = session.rig.base.true_pose()
            out["rig"] = {"time_scale": TIME_SCALE, "scene": "simrig.scene.Scene() with the robot docked at x = 950 mm",
                          "robot_pose": {"x_mm": x, "y_mm": y, "heading_deg": math.degrees(heading)}}
            placements = find_placements(session.rig, session.robot, regions)
            out["placements"] = placements
            for region, p in placements.items():
                say(f"placement {region:12s} table {p['table_mm']} mm  mean image {p['mean_image_px']} px "
                    f"(anchor {p['anchor_px']}, {p['offset_px']} px off)")
            calibrated = CalibratedReacher(Calibration.from_dict(calibration_of(session.rig.scene)))
            skills = Skills(session.robot, build_networks(session.robot), learn=False)
            trials: list[dict[str, Any]] = []
            training = []
            for seed in range(seeds):
                try:
                    nets, info = train_seed(session, seed, sizes, steps)
                except TrainingError as exc:  # counted in the output; the other seeds still run
                    say(f"seed {seed}: training failed: {exc}")
                    training.append({"seed": seed, "error": str(exc)})
                    session.carry_robot(DOCKED_X_MM)
                    continue
                training.append(info)
                for region in regions:
                    place = tuple(placements[region]["table_mm"])
                    methods: list[tuple[str, int | None, Any]] = [("network", size, nets[size]) for size in sizes]
                    methods.append(("calibrated", None, calibrated))
                    for method, size, reacher in methods:
                        trial = {"seed": seed, "method": method, "size": size, "region": region,
                                 **reach_once(session, skills, reacher, place)}
                        trials.append(trial)
                        label = f"{size} samples" if size else "calibrated"
                        figures = ", ".join(f"{key} {trial[key]:.1f}" for key in ("px_vision", "px_true", "mm")
                                            if trial[key] is not None)
                        say(f"seed {seed} {region:12s} {label:11s} {'ok' if trial['ok'] else trial['reason']}"
                            f"{': ' + figures if figures else ''}")
                session.robot.arm.open_gripper()
                session.robot.park()
        finally:
            session.close()
    out["training"] = training
    out["trials"] = trials
    out["summary"] = summarise(trials, regions, sizes)
    out["unmeasurable"] = {
        "total_px_vision": sum(t["px_vision"] is None for t in trials),
        "total_mm": sum(t["mm"] is None for t in trials),
        "by_reason": _count(t["reason"] for t in trials if t["px_vision"] is None or t["mm"] is None),
    }
    out["paper_table_1_px"] = {str(n): {**dict(zip(REGIONS, row[:7])), "mean": row[7]}
                               for n, row in PAPER_TABLE_1.items()}
    out["target_px"] = {str(n): row[7] / 2 for n, row in PAPER_TABLE_1.items()}
    out["wall_time_s"] = round(time.monotonic() - started, 1)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "reaching.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    out["_path"] = str(path)
    return out


def _count(items: Any) -> dict[str, int]:
    counts: dict[str, int] = {}
    for item in items:
        counts[item or "ok"] = counts.get(item or "ok", 0) + 1
    return counts


def _stat(values: list[float]) -> dict[str, Any]:
    return {"mean": round(float(np.mean(values)), 2) if values else None, "n": len(values)}


def summarise(trials: list[dict[str, Any]], regions: tuple[str, ...], sizes: tuple[int, ...]) -> dict[str, Any]:
    summary: dict[str, Any] = {}
    for key in [str(n) for n in sizes] + ["calibrated"]:
        mine = [t for t in trials if (t["method"] == "calibrated" if key == "calibrated" else t["size"] == int(key))]
        cells: dict[str, Any] = {}
        for region in regions:
            here = [t for t in mine if t["region"] == region]
            cells[region] = {
                **{figure: _stat([t[figure] for t in here if t[figure] is not None])
                   for figure in ("px_vision", "px_true", "mm")},
                "attempts": len(here),
                "unmeasured_px_vision": sum(t["px_vision"] is None for t in here),
                "unmeasured_mm": sum(t["mm"] is None for t in here),
                "refused": sum(t["reason"] == OUT_OF_REACH for t in here),
            }
        mean: dict[str, Any] = {}
        for figure in ("px_vision", "px_true", "mm"):
            values = [cells[r][figure]["mean"] for r in regions if cells[r][figure]["mean"] is not None]
            mean[figure] = {"mean": round(float(np.mean(values)), 2) if values else None, "n": len(values),
                            "regions_without_measurement": len(regions) - len(values)}
        mean["attempts"] = sum(cells[r]["attempts"] for r in regions)
        for count in ("unmeasured_px_vision", "unmeasured_mm", "refused"):
            mean[count] = sum(cells[r][count] for r in regions)
        cells["mean"] = mean
        summary[key] = cells
    return summary


# -- printing ----------------------------------------------------------------------------------

def _cell(value: float | None, width: int = 8) -> str:
    return f"{'-':>{width}s}" if value is None else f"{value:{width}.1f}"


def print_tables(out: dict[str, Any]) -> None:
    regions, sizes, summary = out["regions"], out["sizes"], out["summary"]
    keys = [str(n) for n in sizes] + ["calibrated"]
    head = "  " + f"{'samples':>10s} " + " ".join(f"{r:>8s}" for r in regions) + f" {'mean':>8s}"
    print(f"bench.reaching: first-attempt reaching error on the rig (real drivers, noviced.vision; time scale "
          f"{out['rig']['time_scale']:g}), seeds {out['seeds']}, {out['train_steps']} training steps per net")
    print(f"training sets: {out['prefixes']['note']}")
    print("placements (robot docked at x = 950 mm; region: table x, y mm -> mean image column, row px):")
    for region in regions:
        p = out["placements"][region]
        print(f"  {region:12s} ({p['table_mm'][0]:6.0f}, {p['table_mm'][1]:5.0f}) -> ({p['mean_image_px'][0]:5.1f}, "
              f"{p['mean_image_px'][1]:5.1f})  L {p['image_px']['left']}  R {p['image_px']['right']}  "
              f"[anchor {p['anchor_px']}, {p['offset_px']} px off]")
    for figure, title in (("px_vision", "px, vision (paper eq. 1, mean of both images)"),
                          ("px_true", "px, rig ground truth image points (grasp point vs target centre)"),
                          ("mm", "mm, rig ground truth (grasp point to target centre)")):
        print(f"\nfirst-attempt reaching error, {title}; mean over seeds of measured reaches")
        print(head + ("   paper  paper/2" if figure.startswith("px") else ""))
        for key in keys:
            row = summary[key]
            cells = " ".join(_cell(row[r][figure]["mean"]) for r in regions)
            mean = row["mean"][figure]
            marked = _cell(mean["mean"], 7) + ("*" if mean["regions_without_measurement"] else " ")
            line = f"  {key:>10s} {cells} {marked}"
            if figure.startswith("px") and key != "calibrated":
                paper = PAPER_TABLE_1[int(key)][7]
                line += f"  {paper:6.1f}  {paper / 2:7.2f}"
            print(line)
            if figure == "px_vision" and key != "calibrated":
                by_region = dict(zip(REGIONS, PAPER_TABLE_1[int(key)][:7]))
                print(f"  {'paper':>10s} " + " ".join(f"{by_region[r]:8.1f}" for r in regions)
                      + f" {PAPER_TABLE_1[int(key)][7]:7.1f}")
    print("  (* mean of the regions that have a measurement: a region whose every reach was unmeasurable is left out;"
          " counts below)")
    print("\npaper Table 1 (px; same regions, row mean as printed in the paper)")
    print("  " + f"{'samples':>10s} " + " ".join(f"{r:>8s}" for r in REGIONS) + f" {'mean':>8s}")
    for n, row in PAPER_TABLE_1.items():
        print(f"  {n:>10d} " + " ".join(f"{v:8.1f}" for v in row))
    print("\nunmeasured reaches per cell, vision px / mm : attempts")
    print(head)
    for key in keys:
        row = summary[key]
        counts = [_counts(row[r]) for r in [*regions, "mean"]]
        print(f"  {key:>10s} " + " ".join(f"{c:>8s}" for c in counts))
    reasons = out["unmeasurable"]["by_reason"]
    print(f"  reasons: {reasons if reasons else 'none'}")
    print(f"\nJSON: {out['_path']}   wall time {out['wall_time_s']:.0f} s")


def _counts(cell: dict[str, Any]) -> str:
    return f"{cell['unmeasured_px_vision']}/{cell['unmeasured_mm']}:{cell['attempts']}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 seed (and the quick region list); under ~6 min")
    parser.add_argument("--seeds", type=int, default=None, help="seeds (default 3, --quick 1)")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out",
                        help="directory for reaching.json (default bench/out)")
    args = parser.parse_args(argv)
    seeds = args.seeds or (1 if args.quick else 3)
    if seeds < 1:
        parser.error("--seeds must be at least 1")
    regions = QUICK_REGIONS if args.quick else REGIONS
    out = run(args.quick, seeds, args.out, regions, SIZES)
    print_tables(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def summarize(raw: dict[str, Any], out_dir: Path) -> Experiment:
    """The report's view (``bench.report``): error by training-set size, per seed (spread over
    seeds) and per region, beside the paper's Table 1, and the calibrated peer; one plot."""
    from bench.results import Experiment, collisions_with, paper_mm_basis, paper_px_to_mm, seeds_text

    seeds = [int(s) for s in raw["seeds"]]
    sizes = [int(s) for s in raw["sizes"]]
    regions = list(raw["regions"])
    paper = raw["paper_table_1_px"]
    trials = raw["trials"]
    exp = Experiment("reaching", "Reaching error by training-set size and target region", "5.3.3, Table 1, Figure 6",
                     seeds)
    exp.basis = (f"{seeds_text(seeds)} × {len(regions)} placements (one first reach per placement, training-set "
                 "size and seed; each seed trains its own networks): a \"mean of regions\" figure is the mean of "
                 "the seeds' means, its spread over the seeds; a region's figure is over its reaches of all seeds")
    exp.over = f"{seeds_text(seeds)} × {len(regions)} placements"

    def seed_means(method: str, key: str, size: int | None) -> list[float | None]:
        means = []
        for seed in seeds:
            values = [t[key] for t in trials if t["seed"] == seed and t["method"] == method
                      and (size is None or t.get("size") == size) and t.get(key) is not None]
            means.append(sum(values) / len(values) if values else None)
        return means

    for size in sizes:
        # Millimetres by rig truth first, beside the paper's px converted by its own scale (the
        # note under Table 1: 15 px are about 10 mm); then this rig's px beside the paper's px.
        paper_px = paper[str(size)]["mean"]
        exp.add(f"first reach, {size} samples, mean of regions", seed_means("network", "mm", size), "mm",
                paper=paper_px_to_mm(paper_px), paper_basis=paper_mm_basis(paper_px), headline=True)
        exp.add(f"first reach, {size} samples, mean of regions (true image points)",
                seed_means("network", "px_true", size), "px", paper=paper_px, headline=size in (22, 63))
        exp.add(f"first reach, {size} samples, mean of regions (vision)", seed_means("network", "px_vision", size),
                "px", paper=paper_px, note="" if any(seed_means("network", "px_vision", size)) else
                "the gripper's pads were hidden in every reach")
    if any(t["method"] == "calibrated" for t in trials):
        for key, unit in (("mm", "mm"), ("px_true", "px")):
            name = ("first reach, 63 samples, mean of regions (true image points)" if unit == "px"
                    else "first reach, 63 samples, mean of regions")
            exp.add(name, seed_means("calibrated", key, None), unit, method="calibrated (exact calibration)",
                    headline=True)
    for size in sizes:
        for region in regions:
            values = [t["px_true"] for t in trials if t["method"] == "network" and t.get("size") == size
                      and t["region"] == region and t.get("px_true") is not None]
            exp.add(f"{size} samples, {region} (true image points)", values, "px", paper=paper[str(size)][region])
    for method, label in (("network", "novice"), ("calibrated", "calibrated (exact calibration)")):
        mine = [t for t in trials if t["method"] == method]
        if mine and any("collisions" in t for t in mine):
            counts = [collisions_with(t.get("collisions")) for t in mine]
            exp.add("arm collisions with the table or the platform per reach (rig truth)", counts, "collisions",
                    method=label, note=f"{sum(counts)} in {len(mine)} reaches")
    unmeasured = raw.get("unmeasurable", {})
    both = [t for t in trials if t["method"] == "network" and t.get("mm") is not None and t.get("px_true")]
    ratio = sum(t["mm"] for t in both) / sum(t["px_true"] for t in both) if both else None
    scale = (f"NOVICE's first reaches here measured {ratio:.1f} mm of rig-truth error per true px, over {len(both)} "
             "reaches" if ratio is not None else "about 3 mm each at the target")
    exp.notes.append(f"px are this rig's pixels: {scale}; the paper's are about 0.67 mm (its 15 px for 10 mm), so "
                     "its px and ours are not the same measure: the mm rows are the physical comparison, the "
                     "paper's mm being its Table 1 px converted by its own 15 px ≈ 10 mm (21.7 / 16.3 / 12.6 / 11.7 "
                     "px are 14.5 / 10.9 / 8.4 / 7.8 mm).")
    if unmeasured.get("total_px_vision"):
        exp.notes.append(f"{unmeasured['total_px_vision']} reaches had no vision error (a finger pad hidden behind "
                         "the target); their true-image-point and mm errors are counted.")
    exp.plots.append(_plot_by_size(exp, sizes, out_dir))
    return exp


def _plot_by_size(exp: Experiment, sizes: list[int], out_dir: Path) -> str:
    plt = pyplot()

    def series(suffix: str, unit: str, method: str = "novice") -> tuple[list[float | None], list[float | None]]:
        found = {f.name: f for f in exp.figures if f.method == method and f.unit == unit}
        rows = [found.get(f"first reach, {n} samples, mean of regions{suffix}") for n in sizes]
        return [r.value if r else None for r in rows], [r.spread if r else None for r in rows]

    # Millimetres first, where the paper's Table 1 (converted by its 15 px ≈ 10 mm) compares like with
    # like; this rig's px beside, without the paper's px, which are about a quarter of the size.
    fig, (ax_mm, ax_px) = plt.subplots(1, 2, figsize=(9, 3.6))
    values, spreads = series("", "mm")
    ax_mm.errorbar(sizes, [v if v is not None else float("nan") for v in values], yerr=[s or 0.0 for s in spreads],
                   marker="o", capsize=3, label="NOVICE (rig truth)")
    paper = [next((f.paper for f in exp.figures if f.name == f"first reach, {n} samples, mean of regions"
                   and f.unit == "mm"), None) for n in sizes]
    ax_mm.plot(sizes, paper, "k--", marker="s", label="paper (Table 1 converted, 15 px ≈ 10 mm)")
    ax_mm.set_title("mm", fontsize=9)
    for suffix, label in ((" (true image points)", "NOVICE, true image points"), (" (vision)", "NOVICE, vision")):
        values, spreads = series(suffix, "px")
        ax_px.errorbar(sizes, [v if v is not None else float("nan") for v in values],
                       yerr=[s or 0.0 for s in spreads], marker="o", capsize=3, label=label)
    ax_px.set_title("this rig's px (the paper's, about 4x smaller, not drawn)", fontsize=9)
    for ax, unit in ((ax_mm, "mm"), (ax_px, "this rig's px")):
        ax.set_xscale("log")
        ax.set_xticks(sizes, [str(n) for n in sizes])
        ax.set_xlabel("training samples")
        ax.set_ylabel(f"first-reach error ({unit})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Reaching error by training-set size")
    return save(fig, out_dir, "reaching.png")
