"""Arm collisions: the rig checks the arm's links against the table, the platform and the arm
itself along every motion, stops the arm where it touched, and the controller, the driver and
the rig's truth all say so; fingers on the target are a grasp, not a collision.

The HIL test drives the real driver over the rig's PTY; the world tests use the world alone.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

import drivers
from drivers import ArmCollision, DeviceError
from noviced.robot import rig_sections
from simrig.clock import SimClock
from simrig.kinematics import grasp_posture, world_to_arm
from simrig.models import ArmModel, BaseModel
from simrig.rig import Rig
from simrig.scene import Scene
from simrig.world import World

DOCKED_X_MM = 950.0  # platform centre 20 mm short of the standard table's near edge
ABOVE_TABLE = [0.0, 70.0, -60.0, -100.0, 0.0]  # gripper down, about 110 mm above the table top
# From ABOVE_TABLE this posture would put the grasp point about 180 mm below the table top.
INTO_TABLE = [0.0, 30.0, -60.0, -60.0, 0.0]


@pytest.fixture
def docked_rig(tmp_path: Path):
    scene = Scene()
    scene.robot.x_mm = DOCKED_X_MM
    rig = Rig(scene, time_scale=5.0, workdir=tmp_path / "rig")
    yield rig
    rig.close()


@pytest.mark.hil
@pytest.mark.slow
def test_a_move_into_the_table_stops_where_it_touched_and_holds_until_cleared(docked_rig: Rig) -> None:
    table_mm = docked_rig.scene.table.height_mm
    with drivers.open_arm(rig_sections(docked_rig.info())["arm"]) as arm:
        arm.set_speed(100)
        arm.move_to(ABOVE_TABLE)
        assert docked_rig.truth()["collisions"] == []
        with pytest.raises(ArmCollision) as caught:
            arm.move_to(INTO_TABLE)
        assert isinstance(caught.value, DeviceError)
        assert (caught.value.code, caught.value.text) == (25, "COLLISION STOP")
        truth = docked_rig.truth()
        # Stopped at the table top: the fingertips (10 mm beyond the grasp point) touch it,
        # nothing went into it.
        grasp_z = truth["arm"]["grasp_point_mm"][2]
        assert table_mm - 2.0 < grasp_z < table_mm + 15.0, grasp_z
        assert not truth["arm"]["moving"] and truth["arm"]["fault"] == "collision"
        stopped = truth["arm"]["link_deg"]
        assert stopped[1] > INTO_TABLE[1] + 10.0  # well short of the commanded posture
        hits = truth["collisions"]
        assert hits and {h["other"] for h in hits} == {"table"}
        assert {h["link"] for h in hits} <= {"finger_left", "finger_right", "gripper"}
        assert all(0.0 <= h["depth_mm"] < 1.0 and h["during"] == "arm" for h in hits)
        assert all(abs(h["point_mm"][2] - table_mm) < 1.0 for h in hits)
        # Held: every motion is refused with the same error, reads still work.
        assert arm.known_faults() == ("collision",)
        assert arm.status().last_error == 25
        for motion in (lambda: arm.move_by([0, 5, 0, 0, 0]), lambda: arm.move_to(ABOVE_TABLE),
                       lambda: arm.open_gripper(), lambda: arm.ready()):
            with pytest.raises(ArmCollision):
                motion()
        commanded = arm.commanded()  # where it stopped, as the controller reports it
        assert commanded[1] == pytest.approx(stopped[1], abs=0.2)
        assert docked_rig.truth()["arm"]["link_deg"] == pytest.approx(stopped, abs=0.01)
        arm.clear_faults()
        assert arm.known_faults() == () and arm.status().last_error == 0
        arm.move_by([0, 5, 0, 0, 0])  # up, away from the table
        after = docked_rig.truth()
        assert after["arm"]["grasp_point_mm"][2] > grasp_z + 20.0
        assert after["arm"]["fault"] is None and len(after["collisions"]) == len(hits)
    assert docked_rig.clear_collisions() == len(hits) and docked_rig.collisions() == []


class _World:
    def __init__(self, tmp_path: Path, start=(DOCKED_X_MM, 0.0, 0.0)) -> None:
        self.scene = Scene()
        self.clock = SimClock(10.0)
        self.arm = ArmModel(self.clock, seed=1)
        self.arm.speed_pct = 100
        self.base = BaseModel(self.clock, start_pose=start)
        self.world = World(self.scene, self.clock, self.arm, self.base, tmp_path)
        self.world.start()

    def move_arm(self, joints: list[float]) -> None:
        self.arm.move_to(joints)
        self.settle()

    def settle(self) -> None:
        until = max(self.arm.settle_time(), self.arm.gripper_settle_time())
        while self.arm.time_to_settle() > 0 or self.clock.now() < until:
            time.sleep(0.005)
        assert self.world.wait_physics(until)

    def grasp_local(self, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
        target = np.array(self.world.target_state()["position_mm"])
        return world_to_arm(target, self.base.true_pose(), self.scene.arm) + np.array(offset)


@pytest.fixture
def world(tmp_path: Path):
    w = _World(tmp_path)
    yield w
    w.world.close()


def test_fingers_closing_on_the_target_are_a_grasp_not_a_collision(world: _World) -> None:
    world.arm.grip(75.0)
    world.move_arm(grasp_posture(world.grasp_local((0, 0, 60)), world.scene.arm))
    world.move_arm(grasp_posture(world.grasp_local(), world.scene.arm))
    world.arm.grip(0.0)
    world.settle()
    assert 38.0 < world.world.finger_opening_mm() < 42.0  # the fingers are on the target
    world.move_arm(grasp_posture(world.grasp_local((0, 0, 100)), world.scene.arm))
    assert world.world.target_state()["held_and_lifted"]
    assert world.world.collision_list() == [] and world.arm.fault is None


def test_a_descent_beside_the_target_stops_at_the_table_top(world: _World) -> None:
    beside = world.grasp_local((0, 80, 0))
    world.move_arm(grasp_posture(beside + [0, 0, 60], world.scene.arm))
    world.move_arm(grasp_posture(beside + [0, 0, -40], world.scene.arm))  # 30 mm of finger into the table
    assert world.arm.fault == "collision"
    hits = world.world.collision_list()
    assert hits and {h["other"] for h in hits} == {"table"}
    grasp_z = world.world.gripper_point_mm()[2]
    # The grasp point (10 mm above the fingertips) stops about 10 mm above the table top.
    assert grasp_z == pytest.approx(world.scene.table.height_mm + 10.0, abs=2.0)
    # The model is what stopped: the commanded posture is where the joints froze.
    assert world.arm.commanded_deg() == pytest.approx(world.arm.motor_deg(), abs=1e-9)


def test_the_arm_folded_onto_the_platform_and_itself_is_a_collision(tmp_path: Path) -> None:
    world = _World(tmp_path, start=(0.0, 0.0, 0.0))  # far from the table
    try:
        world.move_arm([0.0, 90.0, -170.0, 0.0, 0.0])  # forearm folded down along the waist column
        assert world.arm.fault == "collision"
        hits = world.world.collision_list()
        assert {h["other"] for h in hits} & {"waist_link", "upper_arm", "platform"}, hits
        assert "table" not in {h["other"] for h in hits}
        world.arm.clear_faults()
        world.move_arm([0.0, 90.0, 0.0, 0.0, 0.0])  # unfolding moves away: not a new collision
        assert world.arm.fault is None and len(world.world.collision_list()) == len(hits)
    finally:
        world.world.close()


def test_the_ready_pose_and_a_reach_above_the_table_touch_nothing(world: _World) -> None:
    for posture in ([0.0, 90.0, 0.0, 0.0, 0.0], ABOVE_TABLE, [30.0, 60.0, -60.0, -80.0, 0.0],
                    [-30.0, 40.0, -20.0, -100.0, 90.0], [0.0, 90.0, 0.0, 0.0, 0.0]):
        world.move_arm(posture)
    assert world.world.collision_list() == [] and world.arm.fault is None
    cost = world.world.check_cost
    assert cost["checks"] > 0 and cost["poses"] > 0


def test_a_cup_standing_on_the_table_stops_the_arm_too(tmp_path: Path, monkeypatch) -> None:
    """A distractor with a collision shape (the orange cup) is an obstacle to the arm as the
    table is: a descent onto it stops where the fingers meet its rim."""
    import simrig.world as world_module

    layout = world_module.World._distractor_layout

    def cup_beside_the_target(self: World) -> list:
        tg, top = self.scene.target, self.scene.table.height_mm
        cup = world_module.Distractor("orange cup", "target", (tg.x_mm, tg.y_mm + 120.0, top + 45.0),
                                      world_module.CUP_RGBA, "cylinder", (40.0, 90.0))
        return [cup] + [d for d in layout(self) if d.name != "orange cup"]

    monkeypatch.setattr(world_module.World, "_distractor_layout", cup_beside_the_target)
    world = _World(tmp_path)
    try:
        beside = world.grasp_local((0, 120, 0))
        world.move_arm(grasp_posture(beside + [0, 0, 120], world.scene.arm))  # above the cup's rim
        assert world.arm.fault is None
        world.move_arm(grasp_posture(beside + [0, 0, 20], world.scene.arm))  # down into the cup
        assert world.arm.fault == "collision"
        hits = world.world.collision_list()
        assert hits and {h["other"] for h in hits} == {"orange cup"}, hits
        # Stopped at the rim (90 mm tall), far above where the descent was going.
        assert world.world.gripper_point_mm()[2] > world.scene.table.height_mm + 80.0
    finally:
        world.world.close()
