"""The paper's non-learned alternatives (bench.baselines): linear interpolation of geometry
measurements for turning, and the calibrated inverse-perspective + inverse-kinematics reacher.

Most of this runs on the rig's own camera model and ground-truth kinematics without
rendering: image points come from ``simrig.camera_model.CameraModel.project`` and the
grasp point from ``simrig.kinematics.grasp_point_arm_mm``. One HIL test reaches through the
real drivers and vision. Measured (the model tests are seeded; HIL figures vary a little):

* exact calibration, exact projections: the grasp point on the target's centre to
  < 1e-6 mm; with 0.5 px of Gaussian noise on every image coordinate, mean 1.6 mm, max 3.5;
* the same calibration after the left camera is turned 4 deg on its mount (as
  ``Rig.rotate_camera`` does): tilted, mean 30 mm off; panned, mean 98 mm off and 3 of the
  targets called out of reach. The calibration does not adapt (paper 5.3.1); measuring it
  again (``calibration_of(scene, cameras)``) puts it back on target;
* HIL, vision's centroids on rendered frames: 1.0-1.4 px (vision), 0.2-0.5 px (true
  projections), 0.6-1.1 mm; panned 4 deg: 95-97 mm, 17-28 px.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bench.baselines import (
    BaselineError,
    CalibratedReacher,
    Calibration,
    CalibrationError,
    LinearTurning,
    NotFitted,
    linear_centering,
    linear_paralleling,
)
from noviced import NovicedError
from noviced.nets import adjusting_net, approaching_net, centering_net, reachable, reaching_net
from noviced.robot import ControllerConfig, full_posture
from noviced.skills import Networks, Skills, reaching_error
from noviced.trainer import BackgroundTrainer
from noviced.training import train_turning
from noviced.vision import ImageFeatures, StereoFeatures
from simrig.calibration import calibration_of
from simrig.camera_model import CameraModel
from simrig.kinematics import (
    GRASP_POINT_FROM_WRIST_MM,
    Unreachable,
    grasp_point_arm_mm,
    grasp_posture,
    world_to_arm,
)
from simrig.scene import Scene

SIDES = ("left", "right")


# ---------------------------------------------------------------------------------------
# Linear interpolation of geometry measurements
# ---------------------------------------------------------------------------------------


def _noisy_turns(rng: np.random.Generator, ratios: tuple[float, float], count: int, noise: float) -> tuple:
    theta = rng.uniform(-12.0, 12.0, count)
    theta = np.where(np.abs(theta) < 1.0, np.copysign(1.0, theta), theta)
    change = np.outer(theta, ratios) + rng.normal(0.0, noise, (count, 2))
    return change, theta


def test_linear_turning_recovers_a_known_ratio_from_noisy_samples():
    rng = np.random.default_rng(1)
    ratios = (-7.1, -6.6)  # px per degree in each image (the rig's are about -7 at 1.5 m)
    change, theta = _noisy_turns(rng, ratios, 40, noise=1.5)
    summed, both = linear_centering(), linear_centering(mode="both")
    for x, y in zip(change, theta):
        summed.add(x, [y], source="test")
        both.add(x, [y], source="test")
    (r,) = summed.ratios()
    assert r == pytest.approx(sum(ratios), rel=0.01)
    r_l, r_r = both.ratios()
    assert r_l == pytest.approx(ratios[0], rel=0.02) and r_r == pytest.approx(ratios[1], rel=0.02)
    # The rotation that moves the target by an error of (e_L, e_R): -7 deg's worth here.
    wanted = np.array(ratios) * -7.0
    assert summed.predict(wanted)[0] == pytest.approx(-7.0, abs=0.1)
    assert both.predict(wanted)[0] == pytest.approx(-7.0, abs=0.1)
    batch = summed.predict(np.stack([wanted, 2 * wanted]))
    assert batch.shape == (2, 1) and batch[1, 0] == pytest.approx(2 * batch[0, 0])
    # RMS over its own samples: the noise's worth of rotation, a fraction of a degree.
    assert summed.error() < 0.2


def test_linear_turning_follows_a_changed_ratio_through_superseding_samples():
    rng = np.random.default_rng(2)
    turning = linear_centering(max_samples=30)
    # A longer lens: the same turns move the target further, so the new samples cover the old
    # ones' range and displace them (the eviction policy keeps coverage, so samples beyond the
    # new ones' range would stay until something lands near them).
    for ratios in ((-5.0, -5.0), (-7.0, -7.0)):
        change, theta = _noisy_turns(rng, ratios, 120, noise=0.5)
        for x, y in zip(change, theta):
            turning.add(x, [y])
    assert turning.ratios()[0] == pytest.approx(-14.0, rel=0.03)


def test_linear_turning_without_usable_samples_says_so():
    turning = linear_paralleling()
    with pytest.raises(NotFitted, match="no turns observed"):
        turning.predict([0.1, 0.1])
    assert isinstance(NotFitted("x"), NovicedError)
    assert math.isnan(turning.error())
    turning.add([0.0, 0.0], [0.0])
    with pytest.raises(NotFitted, match="only zero rotations"):
        turning.predict([0.1, 0.1])
    turning.add([0.0, 0.0], [5.0])
    with pytest.raises(NotFitted, match="changed the measurements by nothing"):
        turning.predict([0.1, 0.1])
    # Changes of opposite sign in the two images: their sum says nothing; "both" still works.
    summed, both = linear_paralleling(), linear_paralleling(mode="both")
    for theta in (-6.0, 4.0, 9.0):
        summed.add([0.006 * theta, -0.0058 * theta], [theta])
        both.add([0.006 * theta, -0.0058 * theta], [theta])
    with pytest.raises(NotFitted, match="cancel in their sum"):
        summed.predict([0.1, 0.1])
    assert both.predict([0.06, -0.058])[0] == pytest.approx(10.0)
    with pytest.raises(ValueError):
        turning.add([math.nan, 0.0], [1.0])  # as a network's add: Skills.learn_sample drops it
    with pytest.raises(ValueError, match="mode"):
        linear_centering(mode="mean")
    with pytest.raises(ValueError, match="two inputs"):
        LinearTurning("turning", ["dT_LX"], 256.0)


def test_baselines_beside_networks_in_the_background_trainer_and_kept_out_of_the_store():
    rng = np.random.default_rng(3)
    net, linear = centering_net(), linear_centering()
    reacher = CalibratedReacher(Calibration.from_dict(calibration_of(Scene())))
    change, theta = _noisy_turns(rng, (-7.0, -7.0), 30, noise=1.0)
    for x, y in zip(change, theta):
        net.add(x, [y])
        linear.add(x, [y])
    before = linear.predict([35.0, 35.0])[0]
    trainer = BackgroundTrainer([net, linear, reacher], steps_per_round=100, seed=1)
    try:
        deadline = time.monotonic() + 10.0
        while trainer.stats()["networks"]["centering"]["steps"] < 500 and time.monotonic() < deadline:
            time.sleep(0.02)
        stats = trainer.stats(errors=True)["networks"]
    finally:
        trainer.close()
    assert stats["centering"]["steps"] >= 500
    assert stats["centering_linear"]["steps"] == 0 and stats["centering_linear"]["failures"] == 0
    assert stats["centering_linear"]["samples"] == len(linear.training_set) > 0
    assert stats["centering_linear"]["error"] < 0.3
    assert stats["reaching_calibrated"]["samples"] == 0 and stats["reaching_calibrated"]["failures"] == 0
    assert linear.predict([35.0, 35.0])[0] == before
    for baseline in (linear, reacher):
        with pytest.raises(BaselineError, match="not stored"):
            baseline.state()


# -- turning on the rig's camera model: train_turning + Skills.center / parallel -----------------


class _Base:
    """A platform turning in place; the real one turns 1.2% short (odometry is not perfect)."""

    def __init__(self, pose: tuple[float, float, float]) -> None:
        self.pose = pose

    def turn(self, degrees: float) -> None:
        x, y, heading = self.pose
        self.pose = (x, y, heading + math.radians(degrees * 0.988))


class _ModelRobot:
    """Just what train_turning and Skills' turning operations use, seen through the rig's
    camera model: the target's projection and the near edge's slope, with pixel noise."""

    def __init__(self, scene: Scene, pose: tuple[float, float, float], seed: int) -> None:
        self.scene = scene
        self.base = _Base(pose)
        self.config = ControllerConfig()
        self.cameras = {side: CameraModel(scene.cameras, side) for side in SIDES}
        self.rng = np.random.default_rng(seed)

    def park(self) -> None:
        pass

    def _edge_slope(self, cam: CameraModel) -> float | None:
        table = self.scene.table
        near_x = table.x_mm - table.depth_mm / 2  # a table square to the world x axis (yaw 0)
        points = [cam.project(np.array([near_x, y, table.height_mm]), self.base.pose)
                  for y in np.linspace(-table.length_mm / 2, table.length_mm / 2, 200)]
        points = [p for p in points if cam.in_image(p)]
        if len(points) < 20:
            return None
        u, v = np.array(points).T
        return float(np.polyfit(u, v, 1)[0]) + float(self.rng.normal(0.0, 0.002))

    def look(self) -> StereoFeatures:
        target = self.scene.target
        point = np.array([target.x_mm, target.y_mm, self.scene.table.height_mm + target.height_mm / 2])
        sides = []
        for side in SIDES:
            cam = self.cameras[side]
            uv = cam.project(point, self.base.pose)
            seen = (uv[0] + self.rng.normal(0.0, 0.3), uv[1] + self.rng.normal(0.0, 0.3)) if cam.in_image(uv) else None
            sides.append(ImageFeatures(None, seen, None, self._edge_slope(cam), cam.width, cam.height))
        return StereoFeatures(sides[0], sides[1], time.monotonic())


def _networks(centering: Any, paralleling: Any) -> Networks:
    return Networks(approaching_net(), centering, paralleling, reaching_net(), adjusting_net())


@pytest.mark.parametrize("mode", ["sum", "both"])
def test_linear_turning_centres_and_parallels_the_modelled_robot(mode):
    scene = Scene()
    start = (600.0, 0.0)  # the target stays in both views over the training turns (+-12 deg)
    robot = _ModelRobot(scene, (*start, 0.0), seed=4)
    centering, paralleling = linear_centering(mode=mode), linear_paralleling(mode=mode)
    report = train_turning(robot, [centering], [paralleling], 6, np.random.default_rng(5))  # type: ignore[arg-type]
    assert report.samples == 12 and not report.rejected, report
    # (A few may have superseded a near-identical earlier turn, as in a network's set.)
    assert len(centering.training_set) >= 6 and len(paralleling.training_set) >= 6
    trained = centering.training_set.version
    skills = Skills(robot, _networks(centering, paralleling))  # type: ignore[arg-type]
    for heading in (-8.0, 5.0):
        robot.base.pose = (*start, math.radians(heading))
        result = skills.center()
        assert result.ok, result.reason
        before, after = result.data["center_error_px"], result.data["center_error_after_px"]
        assert abs(sum(after)) / 2 < 0.15 * abs(sum(before)) / 2 + 1.5, (heading, before, after)
        robot.base.pose = (*start, math.radians(heading))
        result = skills.parallel()
        assert result.ok, result.reason
        # Square to the table edge is heading 0, where the two slopes are equal and opposite
        # (the cameras converge), not zero as the paper's desired slope: the summed error
        # cancels them, while "both" weighs them by two slightly different ratios and stops
        # up to a degree short.
        assert abs(math.degrees(robot.base.pose[2])) < (0.75 if mode == "sum" else 1.5), (heading, result.data)
    assert centering.training_set.version == trained + 2  # each turn it made was also a sample


# ---------------------------------------------------------------------------------------
# The calibration
# ---------------------------------------------------------------------------------------


def _exact() -> dict:
    return calibration_of(Scene())


def test_calibration_round_trips_through_a_dict_and_a_toml_file(tmp_path: Path):
    data = _exact()
    calibration = Calibration.from_dict(data)
    assert Calibration.from_dict(calibration.to_dict()) == calibration
    lines = []
    for part, table in data.items():
        lines.append(f"[{part}]")
        for key, value in table.items():
            lines.append(f"{key} = {value!r}")  # Python's repr of ints, floats and lists is TOML
    path = tmp_path / "calibration.toml"
    path.write_text("\n".join(lines) + "\n")
    assert Calibration.from_file(path) == calibration
    # Optional keys: level cameras, no distortion, waist on the centre line.
    del data["left"]["roll_deg"], data["left"]["k1"], data["arm"]["waist_y_mm"]
    data["arm"]["upper_arm_mm"] = 254  # TOML writes whole millimetres as integers
    sparse = Calibration.from_dict(data)
    assert sparse.left.k1 == 0.0 and sparse.left.roll_deg == 0.0 and sparse.arm.upper_arm_mm == 254.0


@pytest.mark.parametrize("edit, key, message", [
    (lambda d: d["left"].__setitem__("focal", 480.0), "left.focal", "unknown"),
    (lambda d: d.__setitem__("middle", {}), "middle", "unknown"),
    (lambda d: d["right"].__setitem__("focal_px", "477"), "right.focal_px", "must be a number"),
    (lambda d: d["arm"].__setitem__("forearm_mm", True), "arm.forearm_mm", "must be a number"),
    (lambda d: d["left"].__setitem__("width", 256.0), "left.width", "must be an integer"),
    (lambda d: d["left"].__setitem__("position_mm", [1.0, 2.0]), "left.position_mm", "list of 3 numbers"),
    (lambda d: d["left"].__setitem__("position_mm", [1.0, "2", 3.0]), "left.position_mm[1]", "must be a number"),
    (lambda d: d["arm"].pop("shoulder_height_mm"), "arm.shoulder_height_mm", "missing"),
    (lambda d: d.pop("right"), "right", "missing"),
    (lambda d: d.__setitem__("arm", 3), "arm", "must be a table"),
    (lambda d: d["right"].__setitem__("focal_px", -1.0), "right.focal_px", "> 0"),
    (lambda d: d["left"].__setitem__("k1", -3.0), "left.k1", "folds back"),
    (lambda d: d["arm"].__setitem__("upper_arm_mm", float("nan")), "arm.upper_arm_mm", "finite"),
])
def test_calibration_loader_names_the_bad_key(edit, key, message):
    data = _exact()
    edit(data)
    with pytest.raises(CalibrationError, match=message) as caught:
        Calibration.from_dict(data)
    assert repr(key) in str(caught.value)
    assert isinstance(caught.value, NovicedError)


def test_unreadable_calibration_file_is_a_calibration_error(tmp_path: Path):
    path = tmp_path / "bad.toml"
    path.write_text("[left\n")
    with pytest.raises(CalibrationError, match="cannot read"):
        Calibration.from_file(path)


def _perturbed_cameras(scene: Scene) -> list[dict[str, CameraModel]]:
    variants = []
    for rot_x, rot_y, hfov in ((0.0, 0.0, None), (4.0, 0.0, None), (0.0, -4.0, None), (3.0, 5.0, 26.0)):
        cams = {side: CameraModel(scene.cameras, side) for side in SIDES}
        cams["left"].perturbation.rot_x_deg, cams["left"].perturbation.rot_y_deg = rot_x, rot_y
        cams["left"].perturbation.hfov_deg = hfov
        variants.append(cams)
    return variants


def test_written_out_calibration_follows_the_rig_camera_model_conventions():
    """Every pixel's ray passes through the point the rig projected there: pose, vergence,
    tilt, principal point and distortion agree with simrig.camera_model, perturbed or not."""
    from simrig.world import PAD_LENGTH_MM  # the world needs PyBullet (no rendering here)

    scene = Scene()
    assert calibration_of(scene)["arm"]["grasp_from_wrist_mm"] == GRASP_POINT_FROM_WRIST_MM
    assert GRASP_POINT_FROM_WRIST_MM == scene.arm.wrist_to_tip_mm - PAD_LENGTH_MM / 2
    rng = np.random.default_rng(6)
    points = np.column_stack([rng.uniform(800, 1500, 50), rng.uniform(-400, 400, 50), rng.uniform(400, 800, 50)])
    for cams in _perturbed_cameras(scene):
        calibration = Calibration.from_dict(calibration_of(scene, cams))
        reacher = CalibratedReacher(calibration)
        for side in SIDES:
            np.testing.assert_allclose(calibration.camera(side).rotation(), cams[side].rotation_platform(),
                                       atol=1e-12)
            checked = 0
            for point in points:
                uv = cams[side].project(point, (0.0, 0.0, 0.0))
                if not cams[side].in_image(uv):
                    continue
                origin, direction = reacher.ray(side, *uv)
                offset = point - origin
                assert np.linalg.norm(offset - (offset @ direction) * direction) < 1e-6
                checked += 1
            assert checked >= 10
    undistorted = Scene()
    undistorted.realism.lens_distortion = False
    assert calibration_of(undistorted)["left"]["k1"] == 0.0


# ---------------------------------------------------------------------------------------
# The calibrated reacher against the rig's ground truth, without rendering
# ---------------------------------------------------------------------------------------

ROBOT_POSES = [(950.0, 0.0, 0.0), (900.0, 80.0, 6.0), (920.0, -60.0, -8.0)]  # docked, x mm, y mm, heading deg
TARGET_PLACES = [(1440.0, 0.0), (1500.0, 60.0), (1470.0, -70.0), (1530.0, -20.0), (1420.0, 90.0), (1480.0, -110.0)]


def _grasp_errors(reacher: CalibratedReacher, cams: dict[str, CameraModel], scene: Scene, noise_px: float = 0.0,
                  rng: np.random.Generator | None = None) -> list[float]:
    """For each docked pose and reachable target place seen by both cameras: how far (mm) the
    reacher's posture puts the grasp point from the target's centre (inf: it said out of reach)."""
    errors = []
    z = scene.table.height_mm + scene.target.height_mm / 2
    for x, y, heading in ROBOT_POSES:
        pose = (x, y, math.radians(heading))
        for tx, ty in TARGET_PLACES:
            centre = np.array([tx, ty, z])
            uv = [cams[side].project(centre, pose) for side in SIDES]
            if not all(cams[side].in_image(p, margin=12.0) for side, p in zip(SIDES, uv)):
                continue
            try:  # only targets the arm can reach
                true_joints = grasp_posture(world_to_arm(centre, pose, scene.arm), scene.arm)
            except Unreachable:
                continue
            if not reachable(true_joints[:3], ControllerConfig().bounds()):
                continue
            seen = np.array([*uv[0], *uv[1]])
            if noise_px and rng is not None:
                seen = seen + rng.normal(0.0, noise_px, 4)
            joints = reacher.predict(seen)
            if not reachable(joints, ControllerConfig().bounds()):
                errors.append(math.inf)
                continue
            grasp = grasp_point_arm_mm(full_posture(joints), scene.arm)
            errors.append(float(np.linalg.norm(grasp - world_to_arm(centre, pose, scene.arm))))
    return errors


def test_calibrated_reacher_puts_the_grasp_point_on_projected_targets():
    scene = Scene()
    cams = {side: CameraModel(scene.cameras, side) for side in SIDES}
    reacher = CalibratedReacher(Calibration.from_dict(calibration_of(scene)))
    exact = _grasp_errors(reacher, cams, scene)
    assert len(exact) >= 12
    assert max(exact) < 1e-6, exact
    noisy = _grasp_errors(reacher, cams, scene, noise_px=0.5, rng=np.random.default_rng(7))
    print(f"\ncalibrated reacher, 0.5 px noise: mean {np.mean(noisy):.2f} mm, max {max(noisy):.2f} mm")
    # The appendix's point: one pixel of disparity is several millimetres of depth at this range.
    assert np.mean(noisy) < 5.0 and max(noisy) < 12.0, noisy


def test_calibrated_reacher_does_not_adapt_to_a_rotated_camera():
    scene = Scene()
    reacher = CalibratedReacher(Calibration.from_dict(calibration_of(scene)))
    results = {}
    for axis in ("x", "y"):
        cams = {side: CameraModel(scene.cameras, side) for side in SIDES}
        # As Rig.rotate_camera("left", axis, 4.0) does.
        setattr(cams["left"].perturbation, f"rot_{axis}_deg", 4.0)
        stale = _grasp_errors(reacher, cams, scene)
        remeasured = _grasp_errors(CalibratedReacher(Calibration.from_dict(calibration_of(scene, cams))), cams, scene)
        finite = [e for e in stale if math.isfinite(e)]
        results[axis] = (float(np.mean(finite)), len(stale) - len(finite))
        assert len(stale) >= 10 and len(finite) >= 5
        assert max(remeasured) < 1e-6  # measuring again, offline, is the cure
    print(f"\nleft camera turned 4 deg, stale calibration: mean grasp-point error (and targets called "
          f"out of reach): tilt {results['x'][0]:.1f} mm ({results['x'][1]}), pan {results['y'][0]:.1f} mm "
          f"({results['y'][1]})")
    assert results["x"][0] > 15.0 and results["y"][0] > 50.0, results


def test_calibrated_reacher_says_nan_when_it_has_no_answer():
    reacher = CalibratedReacher(Calibration.from_dict(_exact()))
    # Rays that meet far beyond the arm's reach (the target at the image centres: ~1 m ahead).
    far = reacher.predict([127.5, 119.5, 127.5, 119.5])
    assert far.shape == (3,) and np.isnan(far).all()
    assert not reachable(far, ControllerConfig().bounds())
    # Rays that diverge (the left camera looking left, the right one right: behind the cameras).
    assert np.isnan(reacher.predict([5.0, 119.5, 250.0, 119.5])).all()
    assert np.isnan(reacher.predict([math.nan, 1.0, 2.0, 3.0])).all()
    batch = reacher.predict([[127.5, 119.5, 127.5, 119.5], [182.5, 157.4, 72.5, 157.4]])
    assert batch.shape == (2, 3) and np.isnan(batch[0]).all() and np.isfinite(batch[1]).all()
    assert reacher.add([1.0, 2.0, 3.0, 4.0], [0.0, 60.0, -80.0]) == "ignored"
    assert len(reacher.training_set) == 0


# ---------------------------------------------------------------------------------------
# HIL: the calibrated reacher through the real drivers and vision
# ---------------------------------------------------------------------------------------

HIL_PLACES = [(1440.0, 0.0), (1500.0, 60.0), (1470.0, -70.0), (1420.0, 90.0), (1530.0, -20.0)]
GRIPPER_HIDDEN = "gripper not seen after reaching"


@pytest.mark.hil
@pytest.mark.slow
def test_calibrated_reacher_on_the_rig(tmp_path: Path):
    from noviced.robot import open_robot  # only the HIL test needs the drivers
    from simrig.rig import Rig

    scene = Scene()
    scene.robot.x_mm = 950.0  # docked at the standard table (as test_controller_hil)
    calibration = Calibration.from_dict(calibration_of(scene))
    rig = Rig(scene, time_scale=10.0, workdir=tmp_path / "rig")
    try:
        with open_robot(rig.info(), ControllerConfig(), speed_pct=100) as robot:
            reacher = CalibratedReacher(calibration)
            skills = Skills(robot, _networks(linear_centering(), linear_paralleling()), learn=False)
            skills.nets.reaching = reacher  # type: ignore[assignment]

            def reach(place: tuple[float, float]) -> tuple[str, float, float, float]:
                robot.park()
                rig.move_target(*place)
                result = skills.reach()
                truth = rig.truth()
                grasp_mm = math.dist(truth["arm"]["grasp_point_mm"], truth["target"]["position_mm"])
                image = truth["image"]
                true_px = reaching_error([*image["left"]["gripper"], *image["right"]["gripper"]],
                                         [*image["left"]["target"], *image["right"]["target"]])
                return result.reason, result.data.get("error_px", math.nan), true_px, grasp_mm

            exact = [reach(place) for place in HIL_PLACES]
            rig.rotate_camera("left", "y", 4.0)
            panned = [reach(place) for place in HIL_PLACES[:2]]
            robot.park()
    finally:
        rig.close()
    print("\ncalibrated reacher on the rig (failure reason, vision px, true px, grasp point to target centre mm):"
          f"\n  exact calibration: {[(r, *np.round(v, 2).tolist()) for r, *v in exact]}"
          f"\n  left camera panned 4 deg: {[(r, *np.round(v, 2).tolist()) for r, *v in panned]}")
    # With the fingers round the target a pad can hide behind it from one camera: no pixel
    # error to measure (as in test_controller_hil), though the ground truth still has one.
    assert all(reason in ("", GRIPPER_HIDDEN) for reason, *_ in exact), exact
    px = np.array([error for reason, error, _, _ in exact if reason == ""])
    true_px, mm = np.array([t for _, _, t, _ in exact]), np.array([g for *_, g in exact])
    assert len(px) >= 3, exact
    # Measured: vision 1.1-1.4 px, true 0.2-0.5 px, grasp point 0.6-1.1 mm from the target's centre.
    assert px.mean() < 3.0 and px.max() < 5.0, exact
    assert true_px.max() < 2.0, exact
    assert mm.mean() < 3.0 and mm.max() < 5.0, exact
    # Stale calibration: ~95 mm off (measured), whether or not vision still sees the gripper.
    assert all(grasp > max(20.0, 5 * mm.mean()) for *_, grasp in panned), (exact, panned)


# ---------------------------------------------------------------------------------------
# The calibration measured from a held chessboard (no rig: corners projected by OpenCV)
# ---------------------------------------------------------------------------------------


def test_gripper_pose_matches_the_rigs_forward_kinematics():
    from bench.baselines import ArmCalibration, gripper_pose
    from simrig.scene import ArmBuild

    build = ArmBuild()
    arm = ArmCalibration(build.waist_x_mm, build.shoulder_height_mm, build.upper_arm_mm, build.forearm_mm, 150.0)
    for joints in ([0, 20, -40, 20, 0], [12, 70, -60, -100, 30], [-20, 5, 10, -15, -10]):
        rotation, origin = gripper_pose(joints, arm)
        grasp = origin + rotation @ np.array([GRASP_POINT_FROM_WRIST_MM, 0.0, 0.0])
        expected = grasp_point_arm_mm(joints, build) + np.array([build.waist_x_mm, 0.0, build.shoulder_height_mm])
        assert np.allclose(grasp, expected, atol=1e-9)


def test_calibrate_from_board_recovers_the_cameras_from_projected_corners():
    import cv2

    from bench.baselines import ArmCalibration, BoardView, calibrate_from_board, gripper_pose
    from simrig.scene import ArmBuild, CalibrationBoard

    exact = Calibration.from_dict(calibration_of(Scene()))
    build, board = ArmBuild(), CalibrationBoard()
    arm = ArmCalibration(build.waist_x_mm, build.shoulder_height_mm, build.upper_arm_mm, build.forearm_mm, 150.0)
    corners = np.array(board.corners_gripper_mm())
    views = []
    for w, s, e, p, r in [(-10, 20, -40, 20, 0), (0, 10, -20, 25, 8), (10, 30, -60, 18, -8), (5, 0, 0, 25, 0),
                          (0, 25, -30, 5, 0), (-8, 20, -40, 35, 5)]:
        rotation, origin = gripper_pose([w, s, e, p, r], arm)
        world = corners @ rotation.T + origin
        seen = {}
        for side in SIDES:
            cam = exact.camera(side)
            to_cam = cam.rotation().T
            rvec = cv2.Rodrigues(to_cam)[0]
            tvec = -to_cam @ np.array(cam.position_mm)
            matrix = np.array([[cam.focal_px, 0, cam.cx], [0, cam.focal_px, cam.cy], [0, 0, 1.0]])
            pixels, _ = cv2.projectPoints(world, rvec, tvec, matrix, np.array([cam.k1, 0, 0, 0, 0.0]))
            seen[side] = pixels.reshape(-1, 2)
        views.append(BoardView((w, s, e, p, r), seen["left"], seen["right"]))
    measured, report = calibrate_from_board(views, corners, board.pattern_size, (256, 240), arm)
    for side in SIDES:
        got, want = measured.camera(side), exact.camera(side)
        assert abs(got.focal_px - want.focal_px) < 1.0
        assert np.linalg.norm(np.subtract(got.position_mm, want.position_mm)) < 2.0
        assert abs(got.yaw_deg - want.yaw_deg) < 0.1 and abs(got.tilt_down_deg - want.tilt_down_deg) < 0.1
        assert report[side]["pose_rms_px"] < 0.05
    assert abs(report["stereo"]["baseline_mm"] - 600.0) < 2.0
