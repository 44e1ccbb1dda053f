"""Imperfect images: per-scene lighting, per-camera gains, sensor noise, JPEG quality, and
distractors in cue-like colours that vision must never take for the target, the gripper or
the table edge (checked against the rig's truth on several seeds)."""

from __future__ import annotations

import math
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_vision import DOCKED, E_DY, G_NEAR_OPEN, SIDES, T_DU, T_DV, Rig, assert_consistent, inside, slope_tolerance

from noviced.vision import Vision
from simrig.camera_server import CameraServer
from simrig.kinematics import grasp_posture
from simrig.scene import Imaging, Scene

SEEDS = (1, 2, 5)


def seeded_standard_scene(seed: int, **realism: bool) -> Scene:
    """The standard table and target, with the image conditions and distractors of ``seed``."""
    scene = Scene(seed=seed)
    scene.imaging = Imaging.from_seed(seed)
    for key, value in realism.items():
        setattr(scene.realism, key, value)
    return scene


def patch_mean(image: np.ndarray, uv: tuple[float, float], half: int = 2) -> np.ndarray:
    u, v = int(round(uv[0])), int(round(uv[1]))
    return image[v - half:v + half + 1, u - half:u + half + 1].reshape(-1, 3).astype(float).mean(axis=0)


def table_point_uv(rig: Rig, side: str) -> tuple[float, float]:
    """A point of the table top beside the target, in one camera."""
    cam = rig.world.cameras[side]
    return cam.project(np.array([1450.0, 180.0, rig.scene.table.height_mm]), rig.base.true_pose())


@pytest.mark.parametrize("seed", SEEDS)
def test_distractors_are_in_view_and_vision_ignores_them(tmp_path: Path, seed: int) -> None:
    rig = Rig(tmp_path, seeded_standard_scene(seed))
    vision = Vision()
    seen: set[str] = set()
    try:
        assert {d.name for d in rig.world.distractors} == {"orange cup", "green book", "yellow floor tape",
                                                            "red locker"}
        # Docked, the gripper above the target: T, G and E_Y against the truth.
        rig.place(DOCKED, (1480.0, 0.0))
        rig.move_arm(grasp_posture(rig.target_in_arm_frame() + [0.0, 0.0, 60.0], rig.scene.arm))
        truth = rig.world.image_points()
        for side, image in rig.render().items():
            seen |= {d["name"] for d in rig.world.distractor_image_boxes(side) if d["in_view"]}
            features = vision.features(image)
            assert_consistent(features)
            assert features.target is not None and features.gripper is not None, (seed, side, features.absent)
            du, dv = (features.target[0] - truth[side]["target"][0], features.target[1] - truth[side]["target"][1])
            assert abs(du) < T_DU and abs(dv) < T_DV, (seed, side, du, dv)
            assert math.dist(features.gripper, truth[side]["gripper"]) < G_NEAR_OPEN, (seed, side)
            edge = rig.world.edge_line(side)
            assert features.edge_y is not None and abs(features.edge_y - edge["e_y"]) < E_DY, (seed, side)
        # From farther back and turned a little (where the floor tape and the locker come into view):
        # the target and the edge are still the true ones.
        rig.place((300.0, 0.0, 0.0), (1480.0, 0.0))
        for heading in (-12.0, 0.0, 12.0):
            rig.place((300.0, 0.0, heading), None)
            truth = rig.world.image_points()
            for side, image in rig.render().items():
                seen |= {d["name"] for d in rig.world.distractor_image_boxes(side) if d["in_view"]}
                features = vision.features(image)
                assert_consistent(features)
                if inside(truth[side]["target"], 14.0):
                    assert features.target is not None, (seed, heading, side, features.absent)
                if features.target is not None:  # never a distractor: always the true target
                    assert truth[side]["target_visible"], (seed, heading, side, features.target)
                    assert math.dist(features.target, truth[side]["target"]) < 1.5, (seed, heading, side)
                edge = rig.world.edge_line(side)
                if features.edge_slope is not None:
                    assert abs(features.edge_slope - edge["slope"]) < slope_tolerance(edge["slope"]), (seed, side)
                if features.edge_y is not None and edge["e_y"] is not None:
                    assert abs(features.edge_y - edge["e_y"]) < E_DY, (seed, heading, side)
                assert features.gripper is None, (seed, heading, side, features.gripper)  # the arm is parked
    finally:
        rig.close()
    assert len(seen) >= 2, seen  # the test is not vacuous: distractors were in the images


def test_every_kind_of_distractor_is_seen_on_some_seed(tmp_path: Path) -> None:
    seen: set[str] = set()
    for seed in (1, 2, 3, 4):
        (tmp_path / str(seed)).mkdir()
        rig = Rig(tmp_path / str(seed), seeded_standard_scene(seed))
        try:
            for x, heading in ((0.0, -12.0), (0.0, 12.0), (300.0, -12.0), (300.0, 0.0), (300.0, 12.0)):
                rig.place((x, 0.0, heading), None)
                for side in SIDES:
                    seen |= {d["name"] for d in rig.world.distractor_image_boxes(side) if d["in_view"]}
        finally:
            rig.close()
    assert seen == {"orange cup", "green book", "yellow floor tape", "red locker"}


def test_distractors_off_leave_the_scene_bare(tmp_path: Path) -> None:
    rig = Rig(tmp_path, seeded_standard_scene(1, distractors=False))
    try:
        assert rig.world.distractors == [] and rig.world.distractor_image_boxes("left") == []
    finally:
        rig.close()


def test_lighting_differs_between_scenes(tmp_path: Path) -> None:
    means = {}
    for seed, lighting in ((1, True), (2, True), (1, False), (2, False)):
        (tmp_path / f"{seed}-{lighting}").mkdir()
        rig = Rig(tmp_path / f"{seed}-{lighting}", seeded_standard_scene(seed, lighting=lighting, camera_gains=False,
                                                                          distractors=False))
        try:
            rig.place((300.0, 0.0, 0.0), (1480.0, 0.0))
            image = rig.world.render("left")
            # The table's top and its near face (vertical: lit by the light's direction).
            face = rig.world.cameras["left"].project(np.array([1340.0, 180.0, 400.0]), rig.base.true_pose())
            means[seed, lighting] = np.concatenate([patch_mean(image, table_point_uv(rig, "left")),
                                                    patch_mean(image, face)])
        finally:
            rig.close()
    # Lit from the seed: the same table top is measurably brighter or darker in one scene.
    # Lit from the seed: the same surfaces differ by several grey levels (a 25-pixel patch's
    # mean carries ~0.5 levels of noise).
    assert np.abs(means[1, True] - means[2, True]).max() > 5.0, means
    # The renderer's default light: alike but for the sensor noise.
    assert np.abs(means[1, False] - means[2, False]).max() < 3.0, means


def test_the_two_cameras_gains_differ(tmp_path: Path) -> None:
    scene = seeded_standard_scene(3, distractors=False)
    rig = Rig(tmp_path, scene)
    try:
        rig.place(DOCKED, (1480.0, 0.0))
        left, right = (patch_mean(rig.world.render(side), table_point_uv(rig, side)) for side in SIDES)
        scene.realism.camera_gains = False
        alike = [patch_mean(rig.world.render(side), table_point_uv(rig, side)) for side in SIDES]
    finally:
        rig.close()
    # BGR patches of the same table top: their ratio is the cameras' gain ratio, channel by channel.
    expected = np.array(scene.imaging.gains_right[::-1]) / np.array(scene.imaging.gains_left[::-1])
    assert np.abs(expected - 1.0).max() > 0.05, expected  # the seed's cameras do differ
    assert np.allclose(right / left, expected, atol=0.04), (right / left, expected)
    assert np.allclose(alike[1] / alike[0], 1.0, atol=0.03), alike


def test_sensor_noise_grows_with_intensity(tmp_path: Path) -> None:
    scene = seeded_standard_scene(1, lighting=False, camera_gains=False, distractors=False)
    rig = Rig(tmp_path, scene)
    try:
        rig.place(DOCKED, None)  # the render is exact: frame-to-frame changes are the noise alone
        frames = np.stack([rig.world.render("left").astype(float) for _ in range(6)])
    finally:
        rig.close()
    level = frames.mean(axis=0)
    var = frames.var(axis=0, ddof=1)
    dark, bright = level < 110, (level > 170) & (level < 235)  # clear of clipping at 0 and 255
    assert dark.sum() > 500 and bright.sum() > 500
    cams = scene.cameras
    for mask in (dark, bright):
        expected = cams.read_noise_var + cams.shot_noise_gain * level[mask].mean()
        assert abs(var[mask].mean() / expected - 1.0) < 0.25, (var[mask].mean(), expected)


def test_jpeg_quality_knob_changes_the_stream(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    try:
        image = rig.world.render("left")
    finally:
        rig.close()
    sizes = {}
    for quality in (40, 95):
        with CameraServer(("left",), jpeg_quality=quality) as server:
            server.publish("left", image)
            with urllib.request.urlopen(server.url("left").replace(".mjpg", ".jpg"), timeout=5) as reply:
                data = reply.read()
        decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert decoded.shape == image.shape
        sizes[quality] = len(data)
    assert sizes[40] < 0.7 * sizes[95], sizes
    assert Scene().realism.jpeg_quality == 80


def test_vision_tune_fits_thresholds_that_find_the_cues(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import tomllib

    from noviced import config, vision_tune

    rig = Rig(tmp_path, seeded_standard_scene(4))
    frames, truths = [], []
    try:
        for place in ((1480.0, 0.0), (1450.0, 80.0)):
            rig.place(DOCKED, place)
            rig.move_arm(grasp_posture(rig.target_in_arm_frame() + [0.0, 0.0, 70.0], rig.scene.arm))
            truth = rig.world.image_points()
            for side, image in rig.render().items():
                path = tmp_path / f"{place[1]:.0f}-{side}.jpg"
                cv2.imwrite(str(path), image, [cv2.IMWRITE_JPEG_QUALITY, 80])
                frames.append(str(path))
                truths.append((truth[side], rig.world.edge_line(side)))
    finally:
        rig.close()
    assert vision_tune.main(frames) == 0
    out = capsys.readouterr()
    fitted = config.from_dict(tomllib.loads(out.out)).vision
    assert fitted != config.default().vision  # fitted, not the defaults echoed
    vision = Vision(fitted)
    for path, (points, edge) in zip(frames, truths):
        features = vision.features(cv2.imread(path))
        assert features.target is not None and math.dist(features.target, points["target"]) < 1.5, path
        assert features.gripper is not None and math.dist(features.gripper, points["gripper"]) < G_NEAR_OPEN, path
        assert features.edge_y is not None and abs(features.edge_y - edge["e_y"]) < E_DY, path
    assert "target 4/4" in out.err and "gripper 4/4" in out.err


def test_vision_tune_names_an_unreadable_frame(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from noviced import vision_tune

    (tmp_path / "junk.jpg").write_bytes(b"not an image")
    assert vision_tune.main([str(tmp_path / "junk.jpg")]) == 2
    assert "junk.jpg" in capsys.readouterr().err
