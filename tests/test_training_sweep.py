"""The reaching sweep's choice of postures (issue 13's cheaper training): a candidate its
own looks so far predict shows no gripper is skipped without moving (``VisibilityMemory``),
which on the rig takes fewer motions, and fewer that give no sample, than a blind sweep of
the same seed. The memory's two rules are checked without a rig first."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

import drivers
from noviced.nets import DEFAULT_IMAGE_SIZE, reaching_net
from noviced.robot import ControllerConfig, Robot, rig_sections
from noviced.training import VisibilityMemory, gripper_vector, train_reaching
from noviced.vision import ImageFeatures, StereoFeatures, Vision
from simrig.rig import Rig
from simrig.scene import Scene

BOUNDS = [(-25.0, 25.0), (20.0, 110.0), (-125.0, -5.0)]
SIZE = (256, 240)


def test_a_posture_among_unseen_neighbours_is_predicted_unseen_and_an_unexplored_one_is_not():
    memory = VisibilityMemory(BOUNDS)
    for joints in ([20.0, 100.0, -20.0], [22.0, 104.0, -15.0], [18.0, 98.0, -25.0]):
        memory.add(joints, None, SIZE)
    assert memory.predicted_unseen([21.0, 101.0, -18.0])
    assert not memory.predicted_unseen([-20.0, 30.0, -110.0])  # far from all three: still tried
    memory.add([21.0, 100.0, -20.0], [100.0, 100.0, 140.0, 100.0], SIZE)
    assert not memory.predicted_unseen([21.0, 101.0, -18.0])  # one neighbour saw it


def test_once_enough_sightings_a_posture_whose_fit_leaves_the_image_is_predicted_unseen():
    memory = VisibilityMemory(BOUNDS, radius=0.0)  # the fit alone
    rng = np.random.default_rng(3)

    def image_of(joints: list[float]) -> list[float]:
        r, s, e = joints
        u, v = 128.0 + 4.0 * r, 60.0 + 1.2 * (s - 20.0) + 0.5 * (e + 125.0)
        return [u - 30.0, v, u + 30.0, v]

    for _ in range(memory.min_fit - 1):
        joints = [float(rng.uniform(-10, 10)), float(rng.uniform(30, 80)), float(rng.uniform(-110, -60))]
        memory.add(joints, image_of(joints), SIZE)
    off_image = [24.0, 105.0, -8.0]  # the right image's u at 254: past its last column
    near_bottom = [0.0, 110.0, -5.0]  # v at 228: low, but inside
    assert image_of(off_image)[2] > SIZE[0] - 1 - memory.margin_px
    assert image_of(near_bottom)[1] < SIZE[1] - 1 - memory.margin_px
    assert not memory.predicted_unseen(off_image)  # one sighting short of a fit
    joints = [5.0, 50.0, -90.0]
    memory.add(joints, image_of(joints), SIZE)
    assert memory.predicted_unseen(off_image)
    assert not memory.predicted_unseen(near_bottom) and not memory.predicted_unseen([0.0, 60.0, -80.0])


def test_a_posture_whose_gripper_would_lie_within_half_the_pads_span_of_a_side_is_predicted_unseen():
    """A pad lies half the pads' span beside G: nearer a side than that, it is cut by the border."""
    def image_of(joints: list[float]) -> list[float]:
        r, s, e = joints
        u, v = 128.0 + 4.0 * r, 60.0 + 1.2 * (s - 20.0) + 0.5 * (e + 125.0)
        return [u - 30.0, v, u + 30.0, v]

    rng = np.random.default_rng(3)
    sightings = [[float(rng.uniform(-10, 10)), float(rng.uniform(30, 80)), float(rng.uniform(-110, -60))]
                 for _ in range(20)]
    beside = [-20.0, 60.0, -80.0]  # the left image's u at 18: 18 px inside, half a 44 px span is 22
    assert memory_margin_case(sightings, image_of, beside, spans=(44.0, 44.0))
    assert not memory_margin_case(sightings, image_of, beside, spans=(None, None))  # no span seen: 4 px
    assert not memory_margin_case(sightings, image_of, beside, spans=(30.0, 30.0))  # a narrower span: fits


def memory_margin_case(sightings: list[list[float]], image_of, posture: list[float],
                       spans: tuple[float | None, float | None]) -> bool:
    memory = VisibilityMemory(BOUNDS, radius=0.0)
    for joints in sightings:
        memory.add(joints, image_of(joints), SIZE, spans)
    return memory.predicted_unseen(posture)


@pytest.fixture
def robot(tmp_path) -> Iterator[tuple[Rig, Robot]]:
    scene = Scene()
    scene.robot.x_mm = 450.0  # 500 mm back from the docked pose, where the controller sweeps
    rig = Rig(scene, time_scale=10.0, workdir=tmp_path)
    opened: list = []
    try:
        sections = rig_sections(rig.info())
        for opener, name in ((drivers.open_base, "base"), (drivers.open_arm, "arm"), (drivers.open_cameras, "cameras")):
            opened.append(opener(sections[name]))
        base, arm, cameras = opened
        arm.set_speed(100)
        yield rig, Robot(base, arm, cameras, Vision(), ControllerConfig())
    finally:
        for device in reversed(opened):
            device.close()
        rig.close()


@pytest.mark.hil
def test_the_predicted_sweep_moves_less_and_wastes_fewer_motions_than_a_blind_one(robot):
    rig, bot = robot
    reports = {}
    for predict in (False, True):
        bot.park()
        net = reaching_net(image_size=DEFAULT_IMAGE_SIZE, joint_ranges_deg=bot.config.bounds(), seed=16)
        started = rig.clock.now()
        report = train_reaching(bot, net, 22, np.random.default_rng(0), predict_visibility=predict)
        reports[predict] = (report, rig.clock.now() - started)
        assert report.samples == 22 and len(net.training_set) == 22
    blind, predicted = reports[False][0], reports[True][0]
    print("\nblind:", blind.motions, blind.rejected, blind.skipped, f"{reports[False][1]:.0f} s",
          "\npredicted:", predicted.motions, predicted.rejected, predicted.skipped, f"{reports[True][1]:.0f} s")
    assert predicted.skipped.get("predicted unseen from this sweep's looks so far", 0) > 0
    assert predicted.motions < blind.motions
    assert sum(predicted.rejected.values()) < sum(blind.rejected.values())
    assert reports[True][1] < reports[False][1]  # robot time
    bot.park()


class _Arm:
    """An arm that goes where it is told; any posture is allowed."""

    class _Limits:
        def check(self, _joints: object) -> None:
            return None

    def __init__(self) -> None:
        self.posture = [0.0, 90.0, 0.0, 0.0, 0.0]
        self.limits = self._Limits()
        self.gripper_command_mm: float | None = None

    def move_to(self, joints: list[float]) -> None:
        self.posture = list(joints)

    def commanded(self) -> list[float]:
        return list(self.posture)


class _Cameras:
    def grab(self, after: float | None = None, timeout: float | None = None) -> None:
        return None


class _NarrowVision:
    """Cameras that see the gripper only while the rotor is within 3 deg of straight ahead
    (a sixth of the sweep's rotor range): a narrow lens."""

    def __init__(self, arm: _Arm) -> None:
        self.arm = arm

    def stereo(self, _pair: object) -> StereoFeatures:
        rotor, shoulder, elbow = self.arm.posture[:3]
        seen = abs(rotor) <= 3.0
        g = (128.0 - 3.0 * rotor, 100.0 + 0.5 * shoulder + 0.3 * elbow)
        side = ImageFeatures(g if seen else None, None, None, None, SIZE[0], SIZE[1], {}, None, 40.0 if seen else None)
        return StereoFeatures(side, side, 0.0)


def test_skipping_costs_no_motion_so_a_narrow_view_is_swept_to_the_end_of_the_motion_budget():
    arm = _Arm()
    robot = Robot(object(), arm, _Cameras(), _NarrowVision(arm), ControllerConfig())  # type: ignore[arg-type]
    net = reaching_net(image_size=DEFAULT_IMAGE_SIZE, joint_ranges_deg=robot.config.bounds(), seed=16)
    report = train_reaching(robot, net, 22, np.random.default_rng(0), max_attempts_factor=6)
    # Most candidates are skipped, free: the sweep still finds every sample, within 6 motions each.
    assert report.samples == 22
    assert report.motions <= 6 * 22
    assert sum(report.skipped.values()) > 6 * 22 - report.motions


# -- re-learning: revisited postures and the view's change -----------------------------------

def _arm_sightings(cameras: dict, postures: list[list[float]]) -> np.ndarray:
    """The grasp point's true image points (G_LX, G_LY, G_RX, G_RY) at each posture, the
    platform at the origin: what the gripper vector is, bar vision's noise."""
    from simrig.kinematics import grasp_point_arm_mm

    arm = Scene().arm
    rows = []
    for r, s, e in postures:
        p = grasp_point_arm_mm([r, s, e, -90.0 - s - e], arm)
        point = np.array([p[0] + arm.waist_x_mm, p[1], p[2] + arm.shoulder_height_mm])
        rows.append([v for side in ("left", "right") for v in cameras[side].project(point, (0.0, 0.0, 0.0))])
    return np.array(rows)


def _postures(rng: np.random.Generator, n: int) -> list[list[float]]:
    # Where the reaching sets' samples lie: in front of the platform, in both cameras' view.
    return [[float(rng.uniform(-15, 15)), float(rng.uniform(40, 95)), float(rng.uniform(-110, -50))]
            for _ in range(n)]


@pytest.mark.parametrize(("change", "carried"), [
    ({"left": {"rot_y_deg": 4.0}, "right": {"rot_x_deg": 4.0}}, True),  # the adaptation experiment's knock
    ({"left": {"hfov_deg": 26.0}, "right": {"hfov_deg": 26.0}}, True),  # both lenses 4 deg narrower
    ({"left": {"moved_mm": (0.0, 40.0, 0.0)}}, False),  # a camera moved 40 mm on its mount
    ({"right": {"moved_mm": (0.0, 0.0, 40.0)}}, False),  # ... upwards
])
def test_a_turned_camera_or_a_new_lens_is_one_homography_per_image_and_a_moved_camera_is_not(change, carried):
    """``ViewChange`` fitted from 22 revisited postures (sightings with 0.15 px of noise) carries
    other postures' old sightings to where the changed cameras show them, within a pixel, when
    cameras turned or lenses changed; when a camera moved, depth enters and the fit's own
    residual is above the controller's threshold, so the set would be swept anew."""
    from noviced.training import ViewChange, spread_postures
    from simrig.camera_model import CameraModel, CameraPerturbation

    build = Scene().cameras
    before = {side: CameraModel(build, side) for side in ("left", "right")}
    after = {side: CameraModel(build, side) for side in ("left", "right")}
    for side, perturbation in change.items():
        after[side].perturbation = CameraPerturbation(**perturbation)
    rng = np.random.default_rng(3)
    known = _postures(rng, 63)
    picked = spread_postures(np.array(known), 22, BOUNDS)  # as the controller's mini sweep picks them
    revisited, others = [known[k] for k in picked], [p for k, p in enumerate(known) if k not in picked]
    # Three times the gripper's spread on a still scene (bench.noise_floor: 0.05 px).
    noise = lambda a: a + rng.normal(0.0, 0.15, a.shape)  # noqa: E731
    fitted = ViewChange.fit(noise(_arm_sightings(before, revisited)), noise(_arm_sightings(after, revisited)))
    assert fitted is not None and fitted.pairs == 22
    threshold = ControllerConfig().view_change_fit_px
    moved = np.abs(_arm_sightings(after, others) - _arm_sightings(before, others)).max()
    assert moved > 10.0  # the change is large: the old sightings are far off without the map
    if carried:
        assert fitted.residual_px <= threshold, fitted.residual_px
        error = np.abs(fitted.apply(_arm_sightings(before, others)) - _arm_sightings(after, others))
        assert error.max() < 1.0, error.max()
    else:
        assert fitted.residual_px > threshold, fitted.residual_px
    if carried:
        # Three of the old samples were taken at the table by reaches, the target beside the
        # pads: those revisits misfit by several pixels, are left out, and the rest still fit.
        old, new = noise(_arm_sightings(before, revisited)), noise(_arm_sightings(after, revisited))
        old[[2, 9, 15], 1] += 6.0
        robust = ViewChange.fit(old, new)
        assert robust is not None and robust.left_out == 3 and robust.pairs == 19, robust
        assert robust.residual_px <= threshold
        assert np.abs(robust.apply(_arm_sightings(before, others)) - _arm_sightings(after, others)).max() < 1.0
        old[[3, 4, 5, 6, 7], 3] -= 6.0  # eight of 22 off: no change common to the set, none carried
        scattered = ViewChange.fit(old, new)
        assert scattered is None or scattered.residual_px > threshold, scattered
    assert ViewChange.fit(np.zeros((ViewChange.MIN_PAIRS - 1, 4)), np.zeros((ViewChange.MIN_PAIRS - 1, 4))) is None


def test_the_revisited_postures_are_spread_over_the_set_and_each_picked_once():
    from noviced.training import spread_postures

    rng = np.random.default_rng(4)
    # Most of the set crowded in one corner of the ranges, a few elsewhere: the spread reaches those.
    crowd = [[rng.uniform(-25, -20), rng.uniform(20, 30), rng.uniform(-125, -115)] for _ in range(50)]
    elsewhere = [[20.0, 100.0, -10.0], [0.0, 65.0, -65.0], [-20.0, 100.0, -120.0], [20.0, 25.0, -10.0]]
    postures = np.array(crowd + elsewhere)
    picked = spread_postures(postures, 8, BOUNDS)
    assert len(picked) == len(set(picked)) == 8
    assert set(range(50, 54)) <= set(picked)  # every outlying posture, with 4 from the crowd
    assert sorted(spread_postures(postures, 100, BOUNDS)) == list(range(54))
    assert spread_postures(postures[:0], 8, BOUNDS) == []


@pytest.mark.hil
def test_with_the_wrist_rolled_with_the_rotor_both_pads_show_in_both_images_16_deg_to_either_side(robot):
    """With the roll fixed, 16 deg of rotor turns the fingers' closing line into one camera's view
    line and one pad hides behind the other there (the reaching bench's left and right regions);
    rolled with the rotor (the default), the gripper is seen in both images on both sides."""
    import dataclasses

    rig, bot = robot
    seen = {}
    for roll in (True, False):
        bot.config = dataclasses.replace(bot.config, roll_with_rotor=roll)
        for rotor in (16.4, -16.4):
            bot.set_arm([rotor, 66.0, -75.0])
            assert bot.arm.commanded()[4] == pytest.approx(rotor if roll else 0.0)
            rig.world.request_frame(rig.clock.now())
            seen[roll, rotor] = gripper_vector(bot.look()) is not None
    bot.park()
    assert seen[True, 16.4] and seen[True, -16.4], seen
    assert not (seen[False, 16.4] and seen[False, -16.4]), seen
