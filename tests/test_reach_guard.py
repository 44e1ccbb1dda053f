"""The reach's guard against driving the grasp point into the table (``Skills.reach``,
``descent_fraction``) and what a collision stop leaves the arm in (``Robot.set_arm_until_contact``):
synthetic image positions and a scripted arm, no rig."""

from __future__ import annotations

import pytest

from noviced.skills import descent_fraction

TARGET = [128.0, 130.0, 100.0, 131.0]  # T in the left and right images (u, v each; v grows downwards)


def test_a_descent_that_ends_at_the_target_is_made_whole():
    high = [128.0, 100.0, 100.0, 101.0]  # 30 rows above T in both images
    half = [128.0, 115.0, 100.0, 116.0]  # half way: the whole descent ends on T
    assert descent_fraction(high, half, TARGET, clearance_px=5.0) == 1.0


def test_a_descent_that_ends_below_the_target_in_both_images_stops_on_the_clearance_line():
    high = [128.0, 110.0, 100.0, 111.0]
    half = [128.0, 130.0, 100.0, 131.0]  # would end 20 rows below T: into the table top
    fraction = descent_fraction(high, half, TARGET, clearance_px=5.0)
    # Rows per whole descent: 40; the line (T + 5 rows) is 25 rows below the start.
    assert fraction == pytest.approx(25.0 / 40.0)
    # Where it stops, the grasp point is on the line in both images, not past it.
    for row in (1, 3):
        assert high[row] + fraction * 2 * (half[row] - high[row]) <= TARGET[row] + 5.0 + 1e-9


def test_the_stop_is_where_the_first_image_reaches_the_line():
    # Falling faster in the left image: the left reaches the line at 0.5, the right at 0.625;
    # the point is below the line in both images only past 0.625.
    high = [128.0, 110.0, 100.0, 111.0]
    half = [128.0, 135.0, 100.0, 131.0]
    assert descent_fraction(high, half, TARGET, clearance_px=5.0) == pytest.approx(25.0 / 40.0)


def test_low_in_one_image_only_is_not_taken_for_the_table():
    high = [128.0, 110.0, 100.0, 111.0]
    half = [128.0, 130.0, 100.0, 119.0]  # left ends 20 below T, right 2 above: nearer, not lower
    assert descent_fraction(high, half, TARGET, clearance_px=5.0) == 1.0


def test_already_below_at_the_start_and_not_descending_stays_up():
    high = [128.0, 140.0, 100.0, 141.0]
    assert descent_fraction(high, high, TARGET, clearance_px=5.0) == 0.0


def test_bad_clearance_is_refused_by_name():
    with pytest.raises(ValueError, match="clearance_px"):
        descent_fraction(TARGET, TARGET, TARGET, clearance_px=-1.0)


class _ArmThatMeetsTheTable:
    """An arm whose first motion ends in a collision stop part way: the controller refuses
    motion until the fault is cleared, and ``commanded`` reads back where it stopped."""

    def __init__(self, stopped_at: list[float]) -> None:
        self.stopped_at = stopped_at
        self.fault = False
        self.moves: list[list[float]] = []
        self.cleared = 0
        self.position = [0.0, 90.0, 0.0, 0.0, 0.0]

    def move_to(self, joints: list[float]) -> None:
        from drivers import ArmCollision

        if self.fault:
            raise ArmCollision("crsplus", 25, "COLLISION STOP")
        self.moves.append(list(joints))
        if len(self.moves) == 1:
            self.position = list(self.stopped_at) + list(joints[3:])
            self.fault = True
            raise ArmCollision("crsplus", 25, "COLLISION STOP")
        self.position = list(joints)

    def clear_faults(self) -> None:
        self.fault = False
        self.cleared += 1

    def commanded(self) -> list[float]:
        return list(self.position)


def test_a_collision_stop_is_acknowledged_and_the_arm_lifted_clear_of_it():
    from noviced.robot import ControllerConfig, Robot
    from noviced.skills import CONTACT_LIFT_FRACTION, Skills

    arm = _ArmThatMeetsTheTable(stopped_at=[2.0, 40.0, -70.0])
    robot = Robot(base=None, arm=arm, cameras=None, vision=None, config=ControllerConfig())  # type: ignore[arg-type]
    stopped = robot.set_arm_until_contact([2.0, 30.0, -60.0])
    assert stopped == [2.0, 40.0, -70.0] and arm.cleared == 1 and not arm.fault
    assert robot.arm_joints3() == stopped  # read back from the arm, not the posture asked for
    lifted = Skills(robot, nets=None, learn=False)._clear_of_contact(stopped)  # type: ignore[arg-type]
    lift = CONTACT_LIFT_FRACTION * robot.config.raise_deg
    assert lifted == [2.0, 40.0 + lift, -70.0 - lift]  # upper arm up, forearm's direction kept
    assert robot.set_arm_until_contact(lifted) is None and arm.position[:3] == lifted


class _ScriptedArm:
    """Postures moved to, and a gripper whose image rows follow the posture linearly: the
    correction from START to END takes the grasp point ``drop`` rows down in both images."""

    START, END = [0.0, 40.0, -70.0], [0.0, 30.0, -60.0]

    def __init__(self, high: list[float], drop: float) -> None:
        self.high, self.drop = high, drop
        self.moves: list[list[float]] = []

    def set_arm_until_contact(self, joints: list[float]) -> list[float] | None:
        self.moves.append(list(joints))
        return None

    def seen_at(self, joints: list[float]) -> list[float]:
        fraction = (joints[1] - self.START[1]) / (self.END[1] - self.START[1])
        u1, v1, u2, v2 = self.high
        return [u1, v1 + fraction * self.drop, u2, v2 + fraction * self.drop]


def _guarded(high: list[float], drop: float, clearance_px: float = 3.0):
    from types import SimpleNamespace

    from noviced.skills import Skills

    arm = _ScriptedArm(high, drop)
    robot = SimpleNamespace(set_arm_until_contact=arm.set_arm_until_contact,
                            config=SimpleNamespace(table_clearance_px=clearance_px))
    skills = Skills(robot, nets=None, learn=False)  # type: ignore[arg-type]
    skills._observe_gripper = arm.seen_at  # type: ignore[method-assign]
    finish, stopped = skills._guarded_correction(arm.START, arm.seen_at(arm.START), arm.END, TARGET)
    return arm, finish, stopped


def test_a_downward_correction_that_would_pass_below_the_target_is_shortened_after_a_look_half_way():
    # Starting 6 rows above T, the correction would end 14 rows below it: past T + 3 in both images.
    arm, finish, stopped = _guarded([128.0, 124.0, 100.0, 125.0], drop=20.0)
    assert stopped is None
    assert arm.moves == [[0.0, 35.0, -65.0]]  # made half way and looked at; the rest is the caller's
    assert finish == pytest.approx([0.0, 40.0 - 10.0 * 9.0 / 20.0, -70.0 + 10.0 * 9.0 / 20.0])
    assert arm.seen_at(finish)[1] == pytest.approx(TARGET[1] + 3.0)


def test_a_downward_correction_that_stays_above_the_line_is_made_whole():
    arm, finish, stopped = _guarded([128.0, 124.0, 100.0, 125.0], drop=8.0)
    assert stopped is None and finish == arm.END and len(arm.moves) == 1


def test_a_correction_that_rises_from_below_the_line_is_made_whole():
    # Already 5 rows below T (past T + 3) and rising: nothing to shorten.
    arm, finish, stopped = _guarded([128.0, 136.0, 100.0, 137.0], drop=-6.0)
    assert stopped is None and finish == arm.END


def test_a_jacobian_probe_that_meets_the_table_is_lifted_clear_and_made_the_other_way():
    """Adjusting's measured Jacobian probes each joint in turn; a probe that lowers the fingers
    onto the table (a camera moved 40 mm, bench scene 10) ended the dock as a device fault.
    It is acknowledged, the arm lifted clear and put back, and that joint probed the other way."""
    from types import SimpleNamespace

    import numpy as np

    from noviced.skills import Skills

    start = [0.0, 60.0, -80.0]
    moves: list[list[float]] = []

    def set_arm_until_contact(joints: list[float]) -> list[float] | None:
        moves.append(list(joints))
        if joints[1] > start[1]:  # the shoulder probe up-and-out lowers the fingers onto the table
            return [joints[0], start[1] + 0.5, joints[2]]
        return None

    config = SimpleNamespace(probe_deg=2.0, raise_deg=20.0)
    robot = SimpleNamespace(config=config, posture_allowed=lambda joints: True,
                            set_arm_until_contact=set_arm_until_contact,
                            set_arm=lambda joints: moves.append(list(joints)))
    skills = Skills(robot, nets=None, learn=False)  # type: ignore[arg-type]
    seen_at = {0: [1.0, 0.0, 0.0, 0.0], 1: [0.0, 1.0, 0.0, 0.0], 2: [0.0, 0.0, 1.0, 0.0]}

    def observe(joints: list[float]) -> list[float]:
        moved = np.subtract(joints, start)
        return (sum(moved[k] * np.array(seen_at[k]) for k in range(3))).tolist()

    skills._observe_gripper = observe  # type: ignore[method-assign]
    jacobian = skills._probe_jacobian(start, [0.0, 0.0, 0.0, 0.0])
    assert jacobian is not None and np.allclose(jacobian, np.column_stack([seen_at[k] for k in range(3)]))
    shoulder_up = [0.0, 62.0, -80.0]
    k = moves.index(shoulder_up)
    assert moves[k + 1][1] > start[1] + 0.5 and moves[k + 2] == start and moves[k + 3] == [0.0, 58.0, -80.0], moves
    assert moves[-1] == start
