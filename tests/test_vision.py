"""Vision (noviced.vision) against the rig's rendered images and its ground truth, plus synthetic
images for the cases a rendered scene cannot stage exactly.

The rig's world is used directly (no serial emulators), as in tests/test_world.py, with
its default realism: lens distortion and Gaussian pixel noise of 2 grey levels.
Ground truth comes from ``World.image_points`` (true projections of the target centre and
the grasp point) and ``World.edge_line`` (true E_Y and slope of the facing edge).

Tolerances, with the errors measured on these scenes (noise seeds 0-3):

* T: |du| < 1.0 px, |dv| < 1.5 px (measured du +0.15..+0.80, median +0.46; dv -0.79..-0.37,
  median -0.57). The rig's renderer draws the scene about half a pixel right of and above
  where its camera model projects it (du ~ +0.5, dv ~ -0.5 on every feature); the visible
  centroid also includes the cylinder's top face (dv slightly negative).
* G in free space, both pads seen: |G - truth| < 2.5 px (median 0.96, max 2.1); near the
  target with the gripper open around it: < 3 px (median 1.2, max 2.4); with the fingers
  closed on it the target hides part of a pad and a finger part of the target: < 8 px
  (measured up to 2.9 px for G and T).
* E_Y: |dE| < 1.5 px (measured -1.09..-0.25, median -0.6: about -0.5 of it is the
  renderer's offset); S: |dS| < 0.01 + 3 % of |S| (median 0.0007, max 0.019 at S = 0.77).

No assertion is on speed (bench/vision.py measures it).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.interfaces import Frame, StereoFrame
from noviced.vision import (
    CUT_BY_BORDER,
    EDGE_SLOPE,
    EDGE_Y,
    FEATURE_NAMES,
    GRIPPER,
    NO_BAND_AT_CENTRE,
    NOT_SEEN,
    OCCLUDED_AT_CENTRE,
    ONE_PAD,
    TARGET,
    ImageFeatures,
    Vision,
    VisionConfig,
    ambiguous,
)
from simrig.clock import SimClock
from simrig.kinematics import grasp_posture, world_to_arm
from simrig.models import ArmModel, BaseModel
from simrig.scene import Scene
from simrig.world import EDGE_RGBA, MARKER_RGBA, TARGET_RGBA, World

READY = [0.0, 90.0, 0.0, 0.0, 0.0]
DOCKED = (950.0, 0.0, 0.0)  # platform centre 20 mm short of the standard table's near edge (mm, mm, deg)
SIDES = ("left", "right")

T_DU, T_DV = 1.0, 1.5
G_FREE, G_NEAR_OPEN, G_NEAR_CLOSED = 2.5, 3.0, 8.0
E_DY = 1.5


def slope_tolerance(slope: float) -> float:
    return 0.01 + 0.03 * abs(slope)


# -- the rig ------------------------------------------------------------------------------------
class Rig:
    """The PyBullet world with its device models, posed directly (no serial emulators)."""

    def __init__(self, workdir: Path, scene: Scene | None = None) -> None:
        self.scene = scene or Scene()
        self.clock = SimClock(10.0)
        self.arm = ArmModel(self.clock, seed=1)
        self.arm.speed_pct = 100
        self.base = BaseModel(self.clock, start_pose=(DOCKED[0], DOCKED[1], math.radians(DOCKED[2])))
        self.world = World(self.scene, self.clock, self.arm, self.base, workdir, publish=None)
        self.world.start()

    def settle(self, until: float) -> None:
        """Wait until the clock and the physics (which may lag it) have both passed ``until``."""
        time.sleep(self.clock.to_wall(max(0.0, until - self.clock.now())))
        assert self.world.wait_physics(until)

    def move_arm(self, joints: list[float]) -> None:
        self.arm.move_to(joints)
        self.settle(self.arm.settle_time())

    def grip(self, width_mm: float) -> None:
        self.arm.grip(width_mm)
        self.settle(self.clock.now() + self.arm.gripper_time_to_settle() + 0.2)

    def place(self, robot: tuple[float, float, float] = DOCKED,
              target: tuple[float, float] | None = (1480.0, 0.0)) -> None:
        """Arm to READY with the gripper open, then the robot (x mm, y mm, heading deg) and the
        target (x mm, y mm on the table) where asked."""
        if self.arm.commanded_deg() != READY or self.arm.gripper_command_mm() < 75.0:
            self.grip(75.0)
            self.move_arm(READY)
        x, y, heading = robot
        self.base.teleport((x, y, math.radians(heading)))
        if target is not None:
            self.world.move_target(*target)
        self.settle(self.clock.now() + 0.3)  # the world mirrors the new poses on its next loops

    def target_in_arm_frame(self) -> np.ndarray:
        position = np.array(self.world.target_state()["position_mm"])
        return world_to_arm(position, self.base.true_pose(), self.scene.arm)

    def render(self) -> dict[str, np.ndarray]:
        return {side: self.world.render(side) for side in SIDES}

    def close(self) -> None:
        self.world.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    r = Rig(tmp_path_factory.mktemp("vision-rig"))
    yield r
    r.close()


@pytest.fixture(scope="module")
def vision() -> Vision:
    return Vision()


def inside(uv: list[float] | None, margin: float, width: int = 256, height: int = 240) -> bool:
    return uv is not None and margin <= uv[0] <= width - 1 - margin and margin <= uv[1] <= height - 1 - margin


def assert_consistent(features: ImageFeatures) -> None:
    """Every feature is either reported or absent with a reason, never both."""
    values = {GRIPPER: features.gripper, TARGET: features.target, EDGE_Y: features.edge_y,
              EDGE_SLOPE: features.edge_slope}
    for name, value in values.items():
        assert (value is None) == (name in features.absent), (name, value, features.absent)
    assert set(features.absent) <= set(FEATURE_NAMES)


# -- rendered rig images: accuracy ---------------------------------------------------------------
ROBOT_POSES = [DOCKED, (700.0, 0.0, 0.0), (900.0, 80.0, 6.0), (800.0, -60.0, -8.0)]
TARGET_PLACES = [(1480.0, 0.0), (1420.0, -120.0), (1560.0, 130.0), (1500.0, 60.0)]


def test_target_matches_the_true_projection(rig, vision):
    measured = 0
    for robot in ROBOT_POSES:
        for place in TARGET_PLACES:
            rig.place(robot, place)
            truth = rig.world.image_points()
            for side, image in rig.render().items():
                features = vision.features(image)
                assert_consistent(features)
                true_uv = truth[side]["target"]
                if not inside(true_uv, 14.0):  # well clear of the border (target radius ~10 px)
                    continue
                assert features.target is not None, (robot, place, side, features.absent)
                du, dv = features.target[0] - true_uv[0], features.target[1] - true_uv[1]
                assert abs(du) < T_DU and abs(dv) < T_DV, (robot, place, side, du, dv)
                measured += 1
    assert measured >= 20


FREE_POINTS = [(260.0, 0.0, 120.0), (300.0, 40.0, 160.0), (340.0, 0.0, 90.0), (340.0, -40.0, 180.0),
               (380.0, 30.0, 110.0), (300.0, -60.0, 120.0), (420.0, 0.0, 90.0)]  # arm frame, mm


def test_gripper_in_free_space_matches_the_grasp_point(rig, vision):
    rig.place(DOCKED, (1900.0, 400.0))  # target far off, out of the way
    centroids = Vision(VisionConfig(gripper_point="midpoint"))
    errors, offsets, centroid_offsets = [], [], []
    for point in FREE_POINTS:
        rig.move_arm(grasp_posture(np.array(point), rig.scene.arm))
        truth = rig.world.image_points()
        for side, image in rig.render().items():
            features = vision.features(image)
            assert_consistent(features)
            assert features.gripper is not None, (point, side, features.absent)
            error = math.dist(features.gripper, truth[side]["gripper"])
            assert error < G_FREE, (point, side, features.gripper, truth[side]["gripper"])
            errors.append(error)
            offsets.append(features.gripper[1] - truth[side]["gripper"][1])
            centroid_offsets.append(centroids.features(image).gripper[1] - truth[side]["gripper"][1])
    # The finger hides the top of its pad: the green's centroid sits ~1 px below the pad's
    # centre in these views; the pads' outlines find the centre (0.6 px median error here).
    assert np.mean(centroid_offsets) > 0.8
    assert abs(np.mean(offsets)) < 0.3 and np.median(errors) < 0.8


def test_gripper_and_target_near_each_other(rig, vision):
    for place in [(1480.0, 0.0), (1450.0, 60.0), (1520.0, 40.0)]:
        rig.place(DOCKED, place)
        local = rig.target_in_arm_frame()
        for height_mm in (60.0, 0.0):  # above the target, then straddling it at grasp height
            rig.move_arm(grasp_posture(local + [0.0, 0.0, height_mm], rig.scene.arm))
            truth = rig.world.image_points()
            for side, image in rig.render().items():
                features = vision.features(image)
                assert_consistent(features)
                assert features.gripper is not None and features.target is not None, (place, side, features.absent)
                assert math.dist(features.gripper, truth[side]["gripper"]) < G_NEAR_OPEN, (place, height_mm, side)
                du, dv = (features.target[0] - truth[side]["target"][0], features.target[1] - truth[side]["target"][1])
                assert abs(du) < T_DU and abs(dv) < T_DV, (place, height_mm, side, du, dv)
        # Closed on the target: the pads and the target partly hide each other.
        rig.grip(0.0)
        truth = rig.world.image_points()
        for side, image in rig.render().items():
            features = vision.features(image)
            assert_consistent(features)
            if features.gripper is not None:
                assert math.dist(features.gripper, truth[side]["gripper"]) < G_NEAR_CLOSED, (place, side)
            if features.target is not None:
                assert math.dist(features.target, truth[side]["target"]) < G_NEAR_CLOSED, (place, side)
        rig.grip(75.0)
        rig.move_arm(grasp_posture(local + [0.0, 0.0, 80.0], rig.scene.arm))


EDGE_POSES = [DOCKED, (800.0, 0.0, 0.0), (600.0, 0.0, 0.0), (300.0, 0.0, 0.0), (950.0, 0.0, 10.0),
              (900.0, 0.0, -20.0), (700.0, 150.0, 15.0), (950.0, -350.0, 30.0), (950.0, 0.0, 45.0),
              (1700.0, -900.0, 90.0)]  # the last one beside the table, facing its right edge


def test_edge_height_and_slope_match_the_true_edge_line(rig, vision):
    for robot in EDGE_POSES:
        rig.place(robot, None)
        for side, image in rig.render().items():
            features = vision.features(image)
            assert_consistent(features)
            truth = rig.world.edge_line(side)
            assert truth is not None and truth["visible"] and truth["e_y"] is not None
            assert features.edge_y is not None and features.edge_slope is not None, (robot, side, features.absent)
            assert abs(features.edge_y - truth["e_y"]) < E_DY, (robot, side, features.edge_y, truth)
            assert abs(features.edge_slope - truth["slope"]) < slope_tolerance(truth["slope"]), (robot, side)


def test_edge_off_the_centre_column_keeps_its_slope_only(rig, vision):
    rig.place((600.0, -200.0, -25.0), None)  # a table corner: the near edge ends before M_X
    for side, image in rig.render().items():
        features = vision.features(image)
        assert_consistent(features)
        truth = rig.world.edge_line(side)
        assert truth["e_y"] is None
        assert features.absent.get(EDGE_Y) == NO_BAND_AT_CENTRE
        assert features.edge_slope is not None
        assert abs(features.edge_slope - truth["slope"]) < slope_tolerance(truth["slope"]), side


# -- rendered rig images: absent features ------------------------------------------------------
def test_turned_away_from_the_table_nothing_is_seen(rig, vision):
    rig.place((950.0, 0.0, 180.0), (1480.0, 0.0))
    for image in rig.render().values():
        features = vision.features(image)
        assert_consistent(features)
        assert features.absent == {name: NOT_SEEN for name in FEATURE_NAMES}


def test_arm_at_ready_is_out_of_view(rig, vision):
    rig.place(DOCKED, (1480.0, 0.0))
    for image in rig.render().values():
        features = vision.features(image)
        assert features.absent[GRIPPER] == NOT_SEEN
        assert features.target is not None and features.edge_y is not None


def test_target_cut_by_the_image_border_is_absent(rig, vision):
    rig.place(DOCKED, None)
    cam = rig.world.cameras["left"]
    z = rig.scene.table.height_mm + rig.scene.target.height_mm / 2
    # The place on the table where the left camera sees the target's centre 2 px inside its
    # right border: the target (~10 px in radius) crosses the border.
    for y in np.arange(0.0, -480.0, -2.0):
        uv = cam.project(np.array([1480.0, y, z]), rig.base.true_pose())
        if uv is not None and uv[0] >= cam.width - 3.0:
            break
    else:
        pytest.fail("no place on the table puts the target at the left camera's border")
    rig.place(DOCKED, (1480.0, float(y)))
    features = vision.features(rig.world.render("left"))
    assert features.target is None and features.absent[TARGET] == CUT_BY_BORDER


def test_features_are_the_same_with_or_without_the_coarse_pass(rig, vision):
    exhaustive = Vision(VisionConfig(coarse_step=1))
    rig.place(DOCKED, (1450.0, 60.0))
    rig.move_arm(grasp_posture(rig.target_in_arm_frame() + [0.0, 0.0, 50.0], rig.scene.arm))
    for image in rig.render().values():
        fast, slow = vision.features(image), exhaustive.features(image)
        assert fast.absent == slow.absent
        for a, b in [(fast.gripper, slow.gripper), (fast.target, slow.target)]:
            assert a is not None and b is not None and a == pytest.approx(b, abs=1e-6)
        assert fast.edge_y == pytest.approx(slow.edge_y, abs=1e-6)
        assert fast.edge_slope == pytest.approx(slow.edge_slope, abs=1e-6)


def test_heavy_extra_noise_on_a_rendered_image_keeps_target_and_edge(rig, vision):
    rig.place(DOCKED, (1480.0, 0.0))
    truth = rig.world.image_points()
    rng = np.random.default_rng(5)
    for side, image in rig.render().items():
        noisy = cv2.add(image, rng.normal(0.0, 8.0, image.shape).round().astype(np.int16), dtype=cv2.CV_8U)
        features = vision.features(noisy)
        assert_consistent(features)
        assert features.absent == {GRIPPER: NOT_SEEN}
        assert math.dist(features.target, truth[side]["target"]) < 2.0
        assert abs(features.edge_y - rig.world.edge_line(side)["e_y"]) < E_DY


def test_stereo_pairs_the_two_images_and_keeps_the_later_capture_time(rig, vision):
    rig.place(DOCKED, (1480.0, 0.0))
    images = rig.render()
    pair = StereoFrame(Frame(images["left"], 10.25, 7), Frame(images["right"], 10.5, 7))
    features = vision.stereo(pair)
    assert features.capture_time == 10.5
    assert features.left == vision.features(images["left"])
    assert features.right == vision.features(images["right"])
    assert features.left.target[0] > features.right.target[0]  # the target lies between the verged cameras


# -- synthetic images ------------------------------------------------------------------------------
WIDTH, HEIGHT = 256, 240
BROWN = (92, 115, 140)  # the rig's table top, BGR


def bgr(rgba: tuple[float, float, float, float], shade: float = 0.85) -> tuple[int, int, int]:
    r, g, b, _ = rgba
    return int(b * 255 * shade), int(g * 255 * shade), int(r * 255 * shade)


RED, GREEN, YELLOW = bgr(TARGET_RGBA), bgr(MARKER_RGBA), bgr(EDGE_RGBA)


def canvas(width: int = WIDTH, height: int = HEIGHT, colour: tuple[int, int, int] = BROWN) -> np.ndarray:
    image = np.empty((height, width, 3), np.uint8)
    image[:] = colour
    return image


SUPERSAMPLE = 8


def blend(image: np.ndarray, colour: tuple[int, int, int], inside) -> None:
    """Blend a shape into the image by its coverage of each pixel, as an ideal camera sees it.
    ``inside(u, v)`` tells for arrays of sample points (image coordinates) which lie in the
    shape; each pixel is sampled 8 x 8 times."""
    height, width = image.shape[:2]
    offsets = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5
    v = (np.arange(height)[:, None] + offsets[None, :]).reshape(-1)
    u = (np.arange(width)[:, None] + offsets[None, :]).reshape(-1)
    hits = inside(u[None, :], v[:, None]).reshape(height, SUPERSAMPLE, width, SUPERSAMPLE)
    cover = hits.mean(axis=(1, 3), dtype=np.float32)[..., None]
    image[:] = np.round(image * (1.0 - cover) + np.array(colour, np.float32) * cover).astype(np.uint8)


def disc(image: np.ndarray, centre: tuple[float, float], radius: float, colour: tuple[int, int, int]) -> None:
    blend(image, colour, lambda u, v: (u - centre[0]) ** 2 + (v - centre[1]) ** 2 <= radius ** 2)


def convex(image: np.ndarray, colour: tuple[int, int, int], polygon: list[tuple[float, float]]) -> None:
    """A convex polygon, vertices clockwise on screen (v down)."""
    def inside(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        result = np.ones(np.broadcast_shapes(u.shape, v.shape), bool)
        for (ua, va), (ub, vb) in zip(polygon, polygon[1:] + polygon[:1]):
            result &= (ub - ua) * (v - va) - (vb - va) * (u - ua) >= 0
        return result
    blend(image, colour, inside)


def band(image: np.ndarray, intercept: float, slope: float, thickness: float, u0: float = -0.5,
         u1: float | None = None) -> None:
    """A yellow band whose top boundary is v = intercept + slope * u, between columns u0 and u1."""
    u1 = image.shape[1] - 0.5 if u1 is None else u1
    a, b = (u0, intercept + slope * u0), (u1, intercept + slope * u1)
    convex(image, YELLOW, [a, b, (b[0], b[1] + thickness), (a[0], a[1] + thickness)])


def test_synthetic_target_centroid_is_sub_pixel(vision):
    for centre in [(100.3, 80.7), (57.5, 190.25), (200.0, 33.9)]:
        image = canvas()
        disc(image, centre, 9.0, RED)
        features = vision.features(image)
        assert features.target == pytest.approx(centre, abs=0.1)
        assert features.absent == {GRIPPER: NOT_SEEN, EDGE_Y: NOT_SEEN, EDGE_SLOPE: NOT_SEEN}


def test_two_similar_red_blobs_are_ambiguous(vision):
    image = canvas()
    disc(image, (80.0, 100.0), 9.0, RED)
    disc(image, (170.0, 110.0), 7.0, RED)
    features = vision.features(image)
    assert features.target is None and features.absent[TARGET] == ambiguous(2)


def test_a_small_red_speck_beside_the_target_is_ignored(vision):
    image = canvas()
    disc(image, (80.0, 100.0), 10.0, RED)
    disc(image, (170.0, 110.0), 3.0, RED)  # ~28 px against ~314: below the ambiguity ratio
    assert vision.features(image).target == pytest.approx((80.0, 100.0), abs=0.1)


def test_a_target_split_by_a_finger_in_front_is_one_target(vision):
    image = canvas()
    disc(image, (120.0, 100.0), 10.0, RED)
    image[85:116, 119:122] = (50, 50, 55)  # a dark finger, 3 px wide, across the target
    features = vision.features(image)
    assert features.target is not None and features.target[0] == pytest.approx(120.0, abs=0.3)


def test_synthetic_target_touching_the_border_is_cut(vision):
    for centre in [(3.0, 120.0), (252.5, 60.0), (128.0, 2.0), (40.0, 237.0)]:
        image = canvas()
        disc(image, centre, 8.0, RED)
        features = vision.features(image)
        assert features.target is None and features.absent[TARGET] == CUT_BY_BORDER, centre


def pads(image: np.ndarray, left: tuple[int, int], right: tuple[int, int], size: tuple[int, int] = (7, 12)) -> None:
    """Two green rectangles with their top-left corners at ``left`` and ``right``."""
    for x0, y0 in (left, right):
        image[y0:y0 + size[1], x0:x0 + size[0]] = GREEN


def test_gripper_is_the_midpoint_of_two_pads(vision):
    image = canvas()
    image[85:97, 97:104] = GREEN  # 7 x 12 px, centre (100, 90.5)
    image[89:101, 137:144] = GREEN  # centre (140, 94.5)
    assert vision.features(image).gripper == pytest.approx((120.0, 92.5), abs=1e-6)


def test_two_pads_give_how_far_apart_they_show_and_one_blob_gives_no_span(vision):
    image = canvas()
    image[85:97, 97:104] = GREEN  # centre (100, 90.5)
    image[89:101, 137:144] = GREEN  # centre (140, 94.5)
    assert vision.features(image).pad_span_px == pytest.approx(math.hypot(40.0, 4.0), abs=1e-6)
    lone = canvas()
    lone[80:96, 100:118] = GREEN
    assert Vision(VisionConfig(single_pad_blob=True)).features(lone).pad_span_px is None
    assert vision.features(canvas()).pad_span_px is None


def test_pads_of_unequal_size_still_give_their_midpoint(vision):
    image = canvas()
    image[84:96, 97:104] = GREEN  # 7 x 12, centre (100, 89.5)
    image[84:96, 137:150] = GREEN  # 13 x 12, centre (143, 89.5)
    centroids = Vision(VisionConfig(gripper_point="midpoint")).features(image).gripper
    assert centroids == pytest.approx((121.5, 89.5), abs=1e-6)
    # The union's centroid is pulled towards the bigger pad.
    union = Vision(VisionConfig(gripper_point="union")).features(image).gripper
    assert union[0] > 127.0 and union[1] == pytest.approx(89.5, abs=1e-6)
    # By their outlines the narrower pad, under 0.8 of its twin's width, has lost its outer
    # side: it is centred half its twin's width (6.5 px) from its inner edge at 103.5.
    assert vision.features(image).gripper == pytest.approx((120.0, 89.5), abs=1e-6)
    # Alike in width, pads of unequal height give their midpoint by their outlines too.
    taller = canvas()
    taller[84:96, 97:104] = GREEN  # 7 x 12, centre (100, 89.5)
    taller[84:104, 137:144] = GREEN  # 7 x 20, centre (140, 93.5)
    assert vision.features(taller).gripper == pytest.approx((120.0, 91.5), abs=1e-6)


def test_a_pad_narrower_than_its_twin_is_centred_half_the_twins_width_from_its_inner_side(vision):
    """Something in front hid the right pad's outer side: its inner edge is still its own."""
    image = canvas()
    image[84:96, 97:109] = GREEN  # 12 wide, centre (102.5, 89.5)
    image[84:96, 141:146] = GREEN  # 5 wide: inner edge at 140.5, so its centre is 146.5
    assert vision.features(image).gripper == pytest.approx((124.5, 89.5), abs=1e-6)
    centroids = Vision(VisionConfig(gripper_point="midpoint")).features(image).gripper
    assert centroids == pytest.approx((122.75, 89.5), abs=1e-6)


def test_one_green_blob_is_not_taken_for_the_gripper(vision):
    image = canvas()
    image[80:96, 100:118] = GREEN
    features = vision.features(image)
    assert features.gripper is None and features.absent[GRIPPER] == ONE_PAD
    closed = Vision(VisionConfig(single_pad_blob=True)).features(image)
    assert closed.gripper == pytest.approx((108.5, 87.5), abs=1e-6)


def test_implausible_green_blobs_are_not_a_gripper(vision):
    three = canvas()
    pads(three, (60, 90), (100, 90))
    three[88:100, 180:187] = GREEN
    assert vision.features(three).absent[GRIPPER] == ambiguous(3)
    far_apart = canvas()
    pads(far_apart, (20, 40), (230, 200))
    assert vision.features(far_apart).absent[GRIPPER].startswith(ambiguous(2))
    # A green fragment far smaller than the pad beside it is no second pad: the pad is alone.
    unequal = canvas()
    unequal[80:84, 60:63] = GREEN  # 12 px (8 after the clean-up rounds its corners)
    unequal[80:100, 90:100] = GREEN  # 200 px, a pad (750 px, as here once, is more than max_pad_area_frac allows)
    assert vision.features(unequal).absent[GRIPPER] == ONE_PAD
    fragment = canvas()
    pads(fragment, (60, 90), (100, 90))
    fragment[94:97, 76:79] = GREEN  # 9 px of speckle between the pads, well clear of both
    assert vision.features(fragment).gripper == pytest.approx((83.0, 95.5), abs=1e-6)


def test_gripper_pad_at_the_border_is_cut(vision):
    image = canvas()
    pads(image, (0, 120), (40, 120))
    assert vision.features(image).absent[GRIPPER] == CUT_BY_BORDER


@pytest.mark.parametrize("intercept,slope", [(180.0, 0.0), (180.3, 0.0), (150.3, 0.138), (210.7, -0.21), (60.4, 1.2)])
def test_synthetic_edge_line_is_recovered(vision, intercept, slope):
    image = canvas()
    band(image, intercept, slope, 10.0)
    features = vision.features(image)
    mx = (WIDTH - 1) / 2
    assert features.edge_y == pytest.approx(intercept + slope * mx, abs=0.15)
    assert features.edge_slope == pytest.approx(slope, abs=0.005)


def test_the_lowest_band_at_the_centre_column_is_reported(vision):
    image = canvas()
    band(image, 90.0, 0.05, 5.0)  # a far edge, higher in the image
    band(image, 180.0, -0.1, 10.0)  # the near edge
    features = vision.features(image)
    assert features.edge_y == pytest.approx(180.0 - 0.1 * 127.5, abs=0.3)
    assert features.edge_slope == pytest.approx(-0.1, abs=0.01)


def test_a_side_edge_meeting_the_near_edge_at_a_corner_does_not_bend_it(vision):
    image = canvas()
    band(image, 170.0, 0.08, 10.0, u0=60.0)  # the near edge from the corner at u = 60 rightwards
    # The side edge recedes from the corner, rising to the left, joined to the near edge's band.
    convex(image, YELLOW, [(-0.5, 120.0), (60.5, 174.8), (60.5, 184.8), (-0.5, 130.0)])
    features = vision.features(image)
    assert features.edge_y == pytest.approx(170.0 + 0.08 * 127.5, abs=0.3)
    assert features.edge_slope == pytest.approx(0.08, abs=0.01)
    # The band ends at the corner, inside the image, and runs out at the right border.
    first, last = features.edge_span
    # (Sampled every edge_column_step columns: the span is that accurate.)
    step = vision.config.edge_column_step
    assert 60.0 - step <= first <= 60.0 + step and last >= WIDTH - 1 - step


def test_a_band_across_the_whole_image_spans_it_and_no_band_has_no_span(vision):
    image = canvas()
    band(image, 150.0, -0.05, 10.0)
    first, last = vision.features(image).edge_span
    assert first == 0.0 and last >= WIDTH - 1 - vision.config.edge_column_step
    assert vision.features(canvas()).edge_span is None


def test_a_table_corner_next_to_the_centre_column_splits_the_two_edges(vision):
    image = canvas()
    corner = (130.5, 168.0)  # the near edge descends onto it from the left, the side edge rises to the right
    near_start, side_end = (-0.5, 168.0 - 0.24 * 131.0), (255.5, 168.0 - 0.6 * 125.0)
    convex(image, YELLOW, [near_start, corner, (corner[0], corner[1] + 10.0), (near_start[0], near_start[1] + 10.0)])
    convex(image, YELLOW, [corner, side_end, (side_end[0], side_end[1] + 6.0), (corner[0], corner[1] + 10.0)])
    features = vision.features(image)
    assert features.edge_y == pytest.approx(168.0 - 0.24 * 3.0, abs=0.3)
    assert features.edge_slope == pytest.approx(0.24, abs=0.01)


def test_at_a_corner_left_of_the_centre_the_flatter_edge_the_robot_faces_gives_the_slope(vision):
    """Seed 106's right image near the table's corner: the edge the robot faces descends
    onto the corner at column 96 (slope +0.26) and the side edge runs away from it across
    the middle column (slope -0.57). The middle band is the side edge; the facing edge's
    slope, span and line at M_X are reported (paralleling on -0.57 turned 35 deg to and fro)."""
    image = canvas()
    corner = (96.5, 170.0)
    near_start, side_end = (-0.5, 170.0 - 0.26 * 97.0), (255.5, 170.0 - 0.57 * 159.0)
    convex(image, YELLOW, [near_start, corner, (corner[0], corner[1] + 10.0), (near_start[0], near_start[1] + 10.0)])
    convex(image, YELLOW, [corner, side_end, (side_end[0], side_end[1] + 6.0), (corner[0], corner[1] + 10.0)])
    features = vision.features(image)
    assert features.edge_slope == pytest.approx(0.26, abs=0.02)
    assert features.edge_y == pytest.approx(170.0 + 0.26 * 31.0, abs=1.0)
    first, last = features.edge_span
    step = vision.config.edge_column_step
    assert first <= step and 96.0 - step <= last <= 96.0 + step  # ends at the corner: the corner is to the right


def test_a_short_flat_piece_at_the_corner_is_not_taken_for_the_facing_edge(vision):
    """Seed 8's right image, the platform askew to the side edge (slope +0.46 across the middle)
    with the table's corner at column 186 and the near edge rising from it (-0.38). Where the
    band's top rounds into the corner, a piece of a dozen columns 0.33 flatter can split off; taken for
    the edge faced, it gave paralleling a slope of 0.125 (3 turns, 0.3 deg in all) and the dock
    went round the table again. An edge the robot faces spans more than a corner's rounding."""
    image = canvas()
    start, bend = (-0.5, 60.0), (170.5, 60.0 + 0.455 * 171.0)
    corner = (186.5, bend[1] + 0.125 * 16.0)
    end = (255.5, corner[1] - 0.38 * 69.0)
    for a, b in ((start, bend), (bend, corner), (corner, end)):
        convex(image, YELLOW, [a, b, (b[0], b[1] + 10.0), (a[0], a[1] + 10.0)])
    features = vision.features(image)
    assert features.edge_slope == pytest.approx(0.455, abs=0.02)
    first, last = features.edge_span
    assert first <= vision.config.edge_column_step and last >= 127.5
    # The piece is there, and it was only its length that kept it from being taken.
    lenient = Vision(dataclasses.replace(vision.config, min_facing_edge_columns=0)).features(image)
    assert lenient.edge_slope == pytest.approx(0.125, abs=0.02), lenient


def test_an_edge_hidden_at_the_centre_column_has_no_height(vision):
    image = canvas()
    band(image, 170.0, 0.1, 10.0)
    image[120:230, 100:156] = (170, 170, 175)  # the arm in front of the band around M_X
    features = vision.features(image)
    assert features.edge_y is None and features.absent[EDGE_Y] == OCCLUDED_AT_CENTRE
    assert features.edge_slope == pytest.approx(0.1, abs=0.01)


def test_an_edge_partly_hidden_from_above_keeps_its_line(vision):
    image = canvas()
    band(image, 170.0, 0.1, 10.0)
    image[150:184, 170:200] = (40, 40, 45)  # fingers hiding the band's top off the centre
    features = vision.features(image)
    assert features.edge_y == pytest.approx(170.0 + 0.1 * 127.5, abs=0.3)
    assert features.edge_slope == pytest.approx(0.1, abs=0.01)


def test_an_edge_ending_before_the_centre_column_gives_a_slope_only(vision):
    image = canvas()
    band(image, 150.0, 0.2, 10.0, u1=100.0)
    features = vision.features(image)
    assert features.absent[EDGE_Y] == NO_BAND_AT_CENTRE
    assert features.edge_slope == pytest.approx(0.2, abs=0.01)


def test_heavy_noise_alone_gives_no_phantom_features(vision):
    rng = np.random.default_rng(11)
    scenes = [canvas()]
    mixed = canvas()
    mixed[:80] = (245, 235, 230)  # white sky
    mixed[:80:2, ::2] = (240, 170, 150)  # light blue checks
    mixed[80:150, 60:200] = (180, 180, 185)  # grey arm
    mixed[150:200, 100:140] = (50, 50, 55)  # dark fingers
    scenes.append(mixed)
    for scene in scenes:
        for _ in range(3):
            noisy = cv2.add(scene, rng.normal(0.0, 8.0, scene.shape).round().astype(np.int16), dtype=cv2.CV_8U)
            features = vision.features(noisy)
            assert features.absent == {name: NOT_SEEN for name in FEATURE_NAMES}


def test_any_image_size_is_handled(vision):
    for width, height in [(640, 480), (160, 120), (8, 6), (1, 1)]:
        image = canvas(width, height)
        if width >= 64:
            disc(image, (width * 0.3, height * 0.4), width / 25, RED)
        features = vision.features(image)
        assert (features.width, features.height) == (width, height)
        assert features.centre_x == (width - 1) / 2
        assert_consistent(features)
        if width >= 64:
            assert features.target == pytest.approx((width * 0.3, height * 0.4), abs=0.15)


def test_views_of_an_image_are_handled(vision):
    image = canvas()
    disc(image, (81.0, 100.0), 9.0, RED)
    full = vision.features(image)
    assert vision.features(np.asfortranarray(image)) == full
    assert vision.features(image[:, ::-1]).target == pytest.approx((WIDTH - 1 - 81.0, 100.0), abs=0.1)
    assert vision.features(image[:, ::2]).target == pytest.approx((40.5, 100.0), abs=0.3)


def test_only_bgr_uint8_images_are_accepted(vision):
    for bad in [np.zeros((10, 10), np.uint8), np.zeros((10, 10, 4), np.uint8), np.zeros((10, 10, 3), np.float32)]:
        with pytest.raises(ValueError, match="BGR uint8"):
            vision.features(bad)


def test_annotate_draws_on_a_copy(vision):
    image = canvas()
    disc(image, (80.0, 100.0), 9.0, RED)
    pads(image, (150, 60), (180, 60))
    band(image, 180.0, 0.1, 10.0)
    features = vision.features(image)
    before = image.copy()
    drawn = vision.annotate(image, features)
    assert np.array_equal(image, before)
    assert drawn.shape == image.shape and drawn.dtype == image.dtype
    changed = np.any(drawn != image, axis=2)
    for u, v in (features.target, features.gripper, (127.5, features.edge_y)):
        assert changed[round(v) - 6:round(v) + 7, round(u) - 6:round(u) + 7].any()


def test_config_is_checked():
    for bad in [{"coarse_step": 0}, {"cleanup_aperture_px": 4}, {"pad_closing_px": 0},
                {"gripper_point": "centroid"}, {"min_edge_columns": 1}]:
        with pytest.raises(ValueError):
            VisionConfig(**bad)


@st.composite
def small_images(draw: st.DrawFn) -> np.ndarray:
    """Random small images: noise, or shapes of the cue colours on a plain ground."""
    height, width = draw(st.integers(1, 48)), draw(st.integers(1, 48))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if draw(st.booleans()):
        return rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    image = canvas(width, height, tuple(int(c) for c in rng.integers(0, 256, 3)))
    for _ in range(draw(st.integers(0, 6))):
        colour = (RED, GREEN, YELLOW)[draw(st.integers(0, 2))]
        x0, y0 = int(rng.integers(0, width)), int(rng.integers(0, height))
        image[y0:y0 + int(rng.integers(1, 30)), x0:x0 + int(rng.integers(1, 60))] = colour
    return image


@settings(max_examples=300, deadline=None)
@given(small_images())
def test_any_image_gives_image_features_and_never_raises(image):
    features = Vision().features(image)
    assert isinstance(features, ImageFeatures)
    assert (features.height, features.width) == image.shape[:2]
    assert_consistent(features)
    for point in (features.gripper, features.target):
        if point is not None:
            assert all(math.isfinite(c) for c in point)
    for value in (features.edge_y, features.edge_slope):
        assert value is None or math.isfinite(value)


# -- cue-coloured things that are not cues: shape tells them apart -----------------------------
def test_a_big_red_thing_beside_the_target_is_not_the_target(vision):
    image = canvas()
    disc(image, (100.0, 150.0), 8.0, RED)
    image[20:120, 150:210] = RED  # a cabinet: 6000 px, far bigger than any target
    features = vision.features(image)
    assert features.target == pytest.approx((100.0, 150.0), abs=0.05), features.absent


def test_an_elongated_or_sparse_red_thing_is_not_the_target(vision):
    image = canvas()
    image[40:44, 30:130] = RED  # a red rod, 25 times longer than wide
    assert vision.features(image).absent.get(TARGET) == NOT_SEEN
    ring = canvas()
    cv2.circle(ring, (120, 120), 20, RED, 2)  # a red hoop: fills little of its bounding box
    assert vision.features(ring).absent.get(TARGET) == NOT_SEEN
    disc(ring, (60.0, 60.0), 8.0, RED)
    assert vision.features(ring).target == pytest.approx((60.0, 60.0), abs=0.05)


def test_pieces_of_a_red_thing_cut_by_an_occluder_are_not_targets(vision):
    image = canvas()
    image[20:80, 150:210] = RED  # a cabinet's top part ...
    image[84:100, 160:180] = RED  # ... and a compact piece of it below an arm in front of it
    disc(image, (70.0, 170.0), 9.0, RED)
    assert vision.features(image).target == pytest.approx((70.0, 170.0), abs=0.05)


def test_a_target_just_below_a_sparse_red_seam_is_the_target(vision):
    """Along a crimson locker's foot, seen beyond the table's far edge, JPEG leaves a thin
    diagonal seam of red pixels (148 px over a 52 x 17 box at seed 117): sparse, it is no solid
    red thing whose cut-off pieces could look like targets, so a target touching it stays."""
    image = canvas()
    for k in range(50):
        image[40 + k // 3:42 + k // 3, 78 + k] = RED  # a 2 px line falling 17 rows over 50 columns
    disc(image, (87.0, 63.0), 6.0, RED)  # its top touches the seam's lower side
    assert vision.features(image).target == pytest.approx((87.0, 63.0), abs=0.6)


def test_a_big_green_thing_is_not_a_pad(vision):
    image = canvas()
    pads(image, (97, 85), (137, 89))
    image[130:170, 20:100] = GREEN  # a green book: 3200 px
    assert vision.features(image).gripper == pytest.approx((120.0, 92.5), abs=1e-6)


def test_a_small_green_speck_is_not_a_pad(vision):
    image = canvas()
    image[85:101, 97:108] = GREEN  # one pad, 11 x 16 = 176 px, centre (102, 92.5)
    image[70:75, 160:168] = GREEN  # a 40 px speck (a JPEG-mixed colour on a teal edge): no second pad
    features = vision.features(image)
    assert features.gripper is None and features.absent[GRIPPER] == ONE_PAD
    image[85:101, 137:148] = GREEN  # the other pad, centre (142, 92.5): the speck is not counted
    assert vision.features(image).gripper == pytest.approx((122.0, 92.5), abs=1e-6)


def test_two_green_seams_along_a_teal_edge_are_not_a_gripper(vision):
    """Along a teal book's edge on the table, JPEG leaves thin seams of pad-green pixels (4-21 px
    measured on the rig): a pair of them spaced like pads is still no gripper (min_pad_px)."""
    image = canvas()
    image[60:90, 40:140] = (110, 128, 0)  # a teal book, BGR
    image[90:93, 60:68] = GREEN  # 24 px seams along its lower edge
    image[90:93, 90:98] = GREEN
    features = vision.features(image)
    assert features.gripper is None and features.absent[GRIPPER] == NOT_SEEN
    pads(image, (150, 150), (190, 150))  # a real gripper below it is found as ever
    assert vision.features(image).gripper == pytest.approx((173.0, 155.5), abs=1e-6)


def test_a_thin_or_l_shaped_green_seam_beside_the_pads_is_no_third_pad(vision):
    """Seed 12 on the realistic rig: beside the gripper, a teal book's edges left a pad-sized seam
    (19 x 5 px, filling 0.44 of its box) that made G "ambiguous: 3 blobs" in every look from one
    place, and the reach failed. A pad is compact (min_pad_fill, max_pad_aspect); three compact
    pads stay ambiguous (test_implausible_green_blobs_are_not_a_gripper)."""
    l_shaped = canvas()
    pads(l_shaped, (97, 85), (137, 89))  # centres (100, 90.5) and (140, 94.5)
    l_shaped[60:63, 170:194] = GREEN  # 24 x 3 along the book's front edge...
    l_shaped[55:60, 170:173] = GREEN  # ... and up its side: 24 x 8, filling under half its box
    features = vision.features(l_shaped)
    assert features.gripper == pytest.approx((120.0, 92.5), abs=1e-6), features.absent
    straight = canvas()
    pads(straight, (97, 85), (137, 89))
    straight[50:53, 170:186] = GREEN  # 16 x 3: as long as a pad is tall, five times longer than wide
    features = vision.features(straight)
    assert features.gripper == pytest.approx((120.0, 92.5), abs=1e-6), features.absent
    # Alone, neither is a pad: no gripper is made of a seam and a pad.
    for seam in (l_shaped, straight):
        seam[85:101, 97:144] = BROWN
        assert vision.features(seam).absent[GRIPPER] == NOT_SEEN


def test_a_red_seam_at_the_foot_of_a_crimson_locker_is_not_the_target(vision):
    """Where a crimson thing meets the brown table top, mixed pixels make a compact red speck
    (21 px at the rig's locker). Ringed by crimson it is a seam, not a target; the same speck on
    the table top alone is a (small, far) target."""
    crimson = (60, 10, 100)  # BGR: H 163, S 230, V 100
    image = canvas()
    image[10:60, 100:160] = crimson  # the locker, its foot hidden behind the table's far edge at row 60
    image[56:61, 150:155] = RED  # the seam at its corner
    features = vision.features(image)
    assert features.target is None and features.absent[TARGET] == NOT_SEEN, features.target
    speck = canvas()
    speck[56:61, 150:155] = RED
    assert vision.features(speck).target == pytest.approx((152.0, 58.0), abs=0.05)
    disc(image, (60.0, 170.0), 8.0, RED)  # the real target elsewhere on the table: T, not the seam
    assert vision.features(image).target == pytest.approx((60.0, 170.0), abs=0.05)
    # A target seen in front of the orange cup (ringed by orange) is the target: the rule judges
    # only seam-sized clusters.
    before_cup = canvas()
    before_cup[145:190, 95:130] = (0, 100, 230)  # the cup, BGR: H 13, S 255
    disc(before_cup, (110.0, 165.0), 6.0, RED)  # about 110 px
    assert vision.features(before_cup).target == pytest.approx((110.0, 165.0), abs=0.3)


def test_a_steep_yellow_stripe_is_not_the_table_edge(vision):
    image = canvas()
    band(image, 150.0, 0.05, 6.0)
    convex(image, YELLOW, [(20.0, 239.5), (60.0, 100.0), (68.0, 100.0), (30.0, 239.5)])  # floor tape, slope ~ -3.5
    features = vision.features(image)
    assert features.edge_y == pytest.approx(150.0 + 0.05 * 127.5, abs=0.3)
    assert features.edge_slope == pytest.approx(0.05, abs=0.01)
    only_tape = canvas()
    convex(only_tape, YELLOW, [(20.0, 239.5), (60.0, 100.0), (68.0, 100.0), (30.0, 239.5)])
    assert vision.features(only_tape).absent.get(EDGE_SLOPE) == NOT_SEEN
