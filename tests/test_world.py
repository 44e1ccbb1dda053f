"""The PyBullet world on its own: rendering agrees with the camera model's ground truth,
the gripper grasps by contact, perturbations and scenes behave as documented."""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from simrig.clock import SimClock
from simrig.kinematics import Unreachable, grasp_posture, world_to_arm
from simrig.models import ArmModel, BaseModel
from simrig.scene import Scene, SceneError
from simrig.world import World

DOCKED_X_MM = 950.0  # platform centre 20 mm short of the standard table's near edge


def red_centroid(image: np.ndarray) -> tuple[float, float, int]:
    """The biggest red blob's centroid and size: the target. Other red pixels in view are the
    crimson locker's rim, where its colour mixes with the table's into the target's hue."""
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    mask = ((hsv[..., 0] < 8) | (hsv[..., 0] > 172)) & (hsv[..., 1] > 120) & (hsv[..., 2] > 60)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if count <= 1:
        return math.nan, math.nan, 0
    ys, xs = np.nonzero(labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])))
    return float(xs.mean()), float(ys.mean()), len(xs)


class WorldHarness:
    def __init__(self, tmp_path: Path, scene: Scene | None = None, start=(DOCKED_X_MM, 0.0, 0.0), time_scale=10.0):
        self.scene = scene or Scene()
        self.clock = SimClock(time_scale)
        self.arm = ArmModel(self.clock, seed=1)
        self.arm.speed_pct = 100
        self.base = BaseModel(self.clock, start_pose=start)
        self.frames: dict[str, np.ndarray] = {}
        self.world = World(self.scene, self.clock, self.arm, self.base, tmp_path,
                           publish=lambda side, image, **stamps: self.frames.__setitem__(side, image))
        self.world.start()

    def move_arm(self, joints: list[float]) -> None:
        self.arm.move_to(joints)
        self.settle(self.arm.settle_time())

    def grip(self, width_mm: float) -> None:
        self.arm.grip(width_mm)
        self.settle(self.clock.now() + self.arm.gripper_time_to_settle() + 0.2)

    def pick(self, local: np.ndarray) -> None:
        """Open, come down onto ``local`` (arm frame, mm) from 60 mm above, close, lift 100 mm."""
        self.arm.grip(75.0)
        self.move_arm(grasp_posture(local + [0, 0, 60], self.scene.arm))
        self.move_arm(grasp_posture(local, self.scene.arm))
        self.grip(0.0)
        self.move_arm(grasp_posture(local + [0, 0, 100], self.scene.arm))

    def settle(self, until: float) -> None:
        """Wait until the clock and the physics (which may lag it) have both passed ``until``."""
        time.sleep(self.clock.to_wall(max(0.0, until - self.clock.now())))
        assert self.world.wait_physics(until)

    def close(self) -> None:
        self.world.close()


@pytest.fixture
def harness(tmp_path):
    h = WorldHarness(tmp_path)
    yield h
    h.close()


def test_rendered_target_is_where_the_camera_model_projects_it(harness):
    truth = harness.world.image_points()
    for side in ("left", "right"):
        assert truth[side]["target_visible"]
        u, v, pixels = red_centroid(harness.world.render(side))
        assert pixels > 100
        tu, tv = truth[side]["target"]
        # The visible centroid includes the target's top face, so it sits a little above the centre.
        assert abs(u - tu) < 1.5 and abs(v - tv) < 4.0, (side, (u, v), (tu, tv))


def test_lens_distortion_is_rendered_as_modelled(tmp_path):
    # Near the image's edge a strong barrel distortion moves the target by pixels; the render must follow the model.
    scene = Scene()
    scene.cameras.distortion_k1 = -0.6
    scene.target.y_mm = 240.0
    h = WorldHarness(tmp_path, scene)
    try:
        cam = h.world.cameras["left"]
        target = np.array(h.world.target_state()["position_mm"])
        distorted = cam.project(target, h.base.true_pose())
        pinhole = cam.project(target, h.base.true_pose(), distorted=False)
        assert abs(distorted[0] - pinhole[0]) > 2.0
        u, _v, pixels = red_centroid(h.world.render("left"))
        assert pixels > 50
        assert abs(u - distorted[0]) < abs(u - pinhole[0])
        assert abs(u - distorted[0]) < 1.0
    finally:
        h.close()


def test_edge_line_truth_matches_the_rendered_highlight(harness):
    image = harness.world.render("left")
    edge = harness.world.edge_line("left")
    assert edge["visible"] and edge["edge"] == "near"
    column = image[:, int(round(harness.world.cameras["left"].principal_point[0]))]
    hsv = cv2.cvtColor(column[None, :, :], cv2.COLOR_BGR2HSV)[0]
    yellow = np.nonzero((abs(hsv[:, 0].astype(int) - 28) < 8) & (hsv[:, 1] > 120))[0]
    # The near edge's band is the lowest yellow run in the centre column; its top is the edge line.
    lowest_run_top = yellow[np.nonzero(np.diff(yellow, prepend=-10) > 1)[0][-1]]
    assert abs(lowest_run_top - edge["e_y"]) < 3.0


def test_gripper_grasps_and_lifts_the_target_by_contact(harness):
    target = np.array(harness.world.target_state()["position_mm"])
    local = world_to_arm(target, harness.base.true_pose(), harness.scene.arm)
    harness.arm.grip(75.0)
    harness.move_arm(grasp_posture(local + [0, 0, 60], harness.scene.arm))
    harness.move_arm(grasp_posture(local, harness.scene.arm))
    assert math.dist(harness.world.gripper_point_mm(), target) < 3.0
    harness.grip(0.0)
    # The fingers stop on the target (40 mm across), they do not close through it.
    assert 38.0 < harness.world.finger_opening_mm() < 42.0
    harness.move_arm(grasp_posture(local + [0, 0, 100], harness.scene.arm))
    state = harness.world.target_state()
    assert state["held_and_lifted"], state
    assert state["lift_mm"] == pytest.approx(100.0, abs=10.0)


def test_a_host_too_slow_for_the_physics_holds_robot_time_and_the_grasp_holds(tmp_path, monkeypatch):
    """Each contact step made to cost 3 ms of wall time: at time scale 10 the physics needs
    about seven times the wall time the clock gives it. Robot time waits for it (the clock is
    held) rather than the world jumping ahead, which tore a held target out of the fingers
    (the grasp-and-lift test lifted 86 mm for 100 on a loaded host)."""
    from simrig import world as world_module

    step = world_module.p.stepSimulation

    def slow_step(*args, **kwargs):
        time.sleep(0.003)
        return step(*args, **kwargs)

    monkeypatch.setattr(world_module.p, "stepSimulation", slow_step)
    h = WorldHarness(tmp_path)
    try:
        target = np.array(h.world.target_state()["position_mm"])
        h.pick(world_to_arm(target, h.base.true_pose(), h.scene.arm))
        state = h.world.target_state()
        assert state["held_and_lifted"], state
        assert state["lift_mm"] == pytest.approx(100.0, abs=10.0)
        assert h.clock.holds > 0 and h.clock.held_wall_s > 0.5, (h.clock.holds, h.clock.held_wall_s)
        assert h.clock.now() - h.world.physics_time < 1.0  # it caught up: nothing was skipped
    finally:
        h.close()


def test_closing_beside_the_target_does_not_pick_it_up(harness):
    target = np.array(harness.world.target_state()["position_mm"])
    local = world_to_arm(target, harness.base.true_pose(), harness.scene.arm)
    harness.pick(local + [0, 70, 0])  # 70 mm beside it
    state = harness.world.target_state()
    assert not state["held_and_lifted"] and state["on_table"]
    assert harness.world.finger_opening_mm() < 2.0


def test_rotating_a_camera_moves_the_image_by_its_angle(harness):
    before = harness.world.image_points()["left"]["target"]
    harness.world.cameras["left"].perturbation.rot_y_deg = 4.0
    harness.world.invalidate()
    after = harness.world.image_points()["left"]["target"]
    shift = after[0] - before[0]
    # 4 deg of pan at ~0.1176 deg/pixel, a little more off-axis.
    assert 30.0 < abs(shift) < 40.0
    u, _, _ = red_centroid(harness.world.render("left"))
    assert abs(u - after[0]) < 1.5


def test_a_still_scene_is_captured_from_its_last_render_and_a_motion_is_rendered(harness):
    time.sleep(0.5)
    stats = harness.world.capture_stats
    rendered, reused, frames = stats.rendered, stats.reused, harness.world.publication.frames
    time.sleep(0.5)
    # The cameras keep capturing on their own clock, but a still scene costs no render.
    assert stats.reused > reused and harness.world.publication.frames > frames
    assert stats.rendered == rendered
    harness.move_arm([20.0, 70.0, -60.0, -100.0, 0.0])
    assert harness.world.wait_published(harness.arm.settle_time())
    assert stats.rendered > rendered + 1


def test_platform_stops_with_a_bumper_fault_at_the_table(tmp_path):
    h = WorldHarness(tmp_path, start=(700.0, 0.0, 0.0))
    try:
        h.base.move(600.0, 300.0)  # would put the front 330 mm into the table
        h.settle(h.clock.now() + 3.0)
        assert "bumper" in h.base.faults
        assert not h.base.moving()
        x, _, _ = h.base.true_pose()
        assert 950.0 < x < 1000.0  # stopped at the edge (front at 1350 mm), not through it
        h.base.clear_faults()
        h.base.move(50.0, 300.0)  # pressing on is stopped again at once
        h.settle(h.clock.now() + 1.0)
        assert "bumper" in h.base.faults and h.base.true_pose()[0] == pytest.approx(x, abs=2.0)
        h.base.clear_faults()
        h.base.move(-100.0, 300.0)  # backing away is allowed
        h.settle(h.clock.now() + 1.0)
        assert not h.base.faults and h.base.true_pose()[0] == pytest.approx(x - 100.0, abs=2.0)
    finally:
        h.close()


def test_arm_segment_change_moves_the_real_gripper_but_not_the_controller(harness):
    posture = [0.0, 70.0, -60.0, -100.0, 0.0]  # gripper down, clear above the table
    harness.move_arm(posture)
    before = harness.world.gripper_point_mm()
    harness.scene.arm.forearm_mm = 274.0
    harness.world.rebuild()
    time.sleep(0.2)
    after = harness.world.gripper_point_mm()
    assert 15.0 < math.dist(before, after) < 25.0
    assert harness.arm.commanded_deg() == pytest.approx(posture)


def test_scene_from_seed_is_reproducible_and_some_need_navigation():
    assert Scene.from_seed(7).to_dict() == Scene.from_seed(7).to_dict()
    assert Scene.from_seed(7).to_dict() != Scene.from_seed(8).to_dict()
    deep = 0
    for seed in range(30):
        scene = Scene.from_seed(seed)
        t, g = scene.table, scene.target
        yaw = math.radians(t.yaw_deg)
        u = (g.x_mm - t.x_mm) * math.cos(yaw) + (g.y_mm - t.y_mm) * math.sin(yaw)
        assert abs(u) < t.depth_mm / 2 and scene.table.height_mm > 0
        deep += (u + t.depth_mm / 2) > 300.0
    assert 4 <= deep <= 20


def test_scene_file_is_strictly_validated(tmp_path):
    good = tmp_path / "scene.toml"
    good.write_text("seed = 3\n[target]\nx_mm = 1500\n[cameras]\nhfov_deg = 28.0\n")
    scene = Scene.from_file(good)
    assert scene.target.x_mm == 1500.0 and scene.cameras.hfov_deg == 28.0 and scene.seed == 3
    for text, fragment in [
        ("[target]\nxx_mm = 1\n", "target.xx_mm"),
        ("[cameras]\nwidth = 'wide'\n", "cameras.width"),
        ("[cameras]\nhfov_deg = 500.0\n", "cameras.hfov_deg"),
        ("[table]\nhighlighted_edges = ['top']\n", "highlighted_edges"),
        ("not toml = = =\n", "cannot read"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(SceneError, match=fragment.replace(".", r"\.")):
            Scene.from_file(bad)


def test_ground_truth_ik_round_trip_and_reach_limit():
    scene = Scene()
    point = np.array([380.0, 60.0, 40.0])
    joints = grasp_posture(point, scene.arm)
    from simrig.kinematics import grasp_point_arm_mm

    assert grasp_point_arm_mm(joints, scene.arm) == pytest.approx(point, abs=1e-6)
    with pytest.raises(Unreachable):
        grasp_posture(np.array([900.0, 0.0, 0.0]), scene.arm)
