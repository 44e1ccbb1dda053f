"""Decisions of the master controller that need no rig: which way round the table, which way
to turn for a target one camera has lost, how it backs away from a table just touched."""

from __future__ import annotations

import math

import pytest

from drivers import DeviceError
from drivers.virtual import VirtualBase
from noviced.master import _nearer_corner, _target_offset
from noviced.robot import back_away, bumped, turn_back
from noviced.skills import GripperScale, Skills, TargetDisparity, reaching_error_mm
from noviced.vision import ImageFeatures, StereoFeatures

WIDTH, HEIGHT = 256, 240
CENTRE = (WIDTH - 1) / 2.0


def view(target_u: float | None = None, span: tuple[float, float] | None = (0.0, WIDTH - 1.0)) -> ImageFeatures:
    target = (target_u, 120.0) if target_u is not None else None
    edge_y = 180.0 if span is not None else None
    return ImageFeatures(None, target, edge_y, 0.0 if span else None, WIDTH, HEIGHT, {}, span)


def pair(left: ImageFeatures, right: ImageFeatures) -> StereoFeatures:
    return StereoFeatures(left, right, 0.0)


def test_a_corner_in_view_decides_the_side():
    # The near edge's band ends at column 150 in the left camera: the corner is to the right.
    side, why = _nearer_corner(pair(view(CENTRE - 30, (0.0, 150.0)), view(CENTRE - 30)), 0.0, 40.0)
    assert (side, why) == (-1.0, "corner in view")
    side, why = _nearer_corner(pair(view(CENTRE + 30), view(CENTRE + 30, (90.0, WIDTH - 1.0))), 0.0, 40.0)
    assert (side, why) == (1.0, "corner in view")


def test_a_toed_in_camera_that_sees_no_edge_looks_past_the_table():
    # The left camera looks to the robot's right; it sees no edge where the right one does.
    side, why = _nearer_corner(pair(view(None, None), view(CENTRE)), 0.0, 40.0)
    assert (side, why) == (-1.0, "corner in view")


def test_a_band_end_near_the_border_is_lens_bending_not_a_corner():
    side, why = _nearer_corner(pair(view(CENTRE + 20, (10.0, WIDTH - 1.0)), view(CENTRE + 20)), 0.0, 40.0)
    assert (side, why) == (-1.0, "target side")


def test_without_a_corner_the_target_side_then_the_squaring_turn():
    assert _nearer_corner(pair(view(CENTRE - 25), view(CENTRE - 15)), 0.0, 40.0) == (1.0, "target side")
    assert _nearer_corner(pair(view(CENTRE + 25), view(None)), 0.0, 40.0) == (-1.0, "target side")
    # Out of view: the target was straight ahead before a turn to the right, so it is on the left.
    assert _nearer_corner(pair(view(None), view(None)), -12.0, 40.0) == (1.0, "squaring turn")
    assert _nearer_corner(pair(view(None), view(None)), 12.0, 40.0) == (-1.0, "squaring turn")


def test_target_offset_uses_the_cameras_that_see_it():
    assert _target_offset(pair(view(CENTRE + 10), view(CENTRE + 30))) == 20.0
    assert _target_offset(pair(view(None), view(CENTRE - 8))) == -8.0
    assert _target_offset(pair(view(None), view(None))) is None


def at(u: float | None, v: float = 40.0) -> ImageFeatures:
    return ImageFeatures(None, (u, v) if u is not None else None, None, None, WIDTH, HEIGHT, {}, None)


def test_a_one_camera_search_turns_towards_the_stereo_middle_by_the_learned_disparity():
    skills = Skills(robot=None, nets=None)  # type: ignore[arg-type]  # the decision needs neither
    # Seed 124's first look: the right camera sees the target right of its centre, the left
    # one has lost it. Without sightings to go by, towards the side of the image it is on.
    first = pair(at(None), at(167.0, 27.0))
    assert skills.search_direction(first) is True
    # Far from the table (high in the images) the toed-in cameras see it ~160 px apart, the
    # left image further left: the left camera's view would be near its left border, so the
    # stereo middle is to the left.
    for v, disparity in ((25.0, -162.0), (28.0, -158.0), (31.0, -160.0), (120.0, 20.0), (123.0, 18.0), (118.0, 22.0)):
        skills.disparity.observe(pair(at(CENTRE + disparity / 2, v), at(CENTRE - disparity / 2, v)))
    assert skills.disparity.at_row(27.0) == -160.0
    assert skills.search_direction(first) is False
    # Near (low in the images) the disparity is small: the image side decides again.
    assert skills.search_direction(pair(at(None), at(160.0, 121.0))) is True
    assert skills.search_direction(pair(at(100.0, 121.0), at(None))) is False
    # A row no sighting was near: no extrapolation, the image side.
    assert skills.disparity.at_row(70.0) is None
    assert skills.search_direction(pair(at(None), at(140.0, 70.0))) is True
    assert skills.search_direction(pair(at(None), at(None))) is None


def test_the_disparity_memory_ignores_one_camera_looks_and_forgets_the_oldest():
    memory = TargetDisparity(max_samples=4)
    memory.observe(pair(at(None), at(100.0)))
    assert len(memory) == 0
    for disparity in (10.0, 10.0, 10.0, 50.0, 50.0, 50.0):
        memory.observe(pair(at(100.0 + disparity), at(100.0)))
    assert len(memory) == 4 and memory.at_row(40.0) == 50.0


class RetrippingBase(VirtualBase):
    """A platform whose bumper trips again after the touch, ``trips`` times: each of those
    backwards moves ends ``short_mm`` out with a bumper fault stop, as the rig's does when the
    switch closes anew while the platform brakes into the table."""

    def __init__(self, trips: int, short_mm: float = 4.0, fault: str = "bumper") -> None:
        super().__init__()
        self.trips, self.short_mm, self.fault = trips, short_mm, fault
        self.moves: list[float] = []

    def _move(self, distance_mm: float, speed_mm_s: float | None, wait: bool) -> None:
        self.moves.append(distance_mm)
        if distance_mm < 0 and self.trips > 0:
            self.trips -= 1
            super()._move(-self.short_mm, speed_mm_s, wait)
            self.fault_stop(self.fault)
            raise DeviceError("virtual base", 4, f"MOVE ended by fault: {self.fault}", faults=(self.fault,))
        super()._move(distance_mm, speed_mm_s, wait)


def _backed_mm(base: VirtualBase) -> float:
    odometry = base.odometry()
    return -odometry.x_mm  # the platform starts at the origin facing +x


def test_a_back_off_that_the_bumper_ends_again_is_acknowledged_and_the_rest_backed():
    base = RetrippingBase(trips=2)
    base.fault_stop("bumper")  # the touch that ended the approach, still latched
    try:
        back_away(base, 120.0)
        assert base.moves == pytest.approx([-120.0, -116.0, -112.0])
        assert _backed_mm(base) == pytest.approx(120.0, abs=1e-6)
        assert base.status().faults == ()
    finally:
        base.close()


def test_a_bumper_stop_that_persists_while_backing_off_raises_after_three_motions():
    base = RetrippingBase(trips=5)
    try:
        with pytest.raises(DeviceError) as raised:
            back_away(base, 120.0)
        assert bumped(raised.value)
        assert len(base.moves) == 3 and math.isclose(_backed_mm(base), 12.0, abs_tol=1e-6), base.moves
    finally:
        base.close()


def test_another_fault_while_backing_off_raises_at_once():
    base = RetrippingBase(trips=1, fault="estop")
    try:
        with pytest.raises(DeviceError) as raised:
            back_away(base, 120.0)
        assert not bumped(raised.value) and base.moves == [-120.0]
    finally:
        base.close()


@pytest.mark.parametrize(("turned", "heading_after"), [(40.0, 35.0), (-40.0, -35.0), (3.0, 0.0), (0.1, 0.1)])
def test_a_turn_the_bumper_ended_is_turned_back_a_little(turned, heading_after):
    base = VirtualBase()
    try:
        base.turn(turned)
        base.fault_stop("bumper")
        turn_back(base, turned)
        assert math.degrees(base.odometry().heading_rad) == pytest.approx(heading_after, abs=1e-6)
    finally:
        base.close()


def _gripper_view(span_px: float | None) -> ImageFeatures:
    return ImageFeatures((100.0, 100.0), None, None, None, WIDTH, HEIGHT, {}, None, span_px)


def test_the_error_at_the_gripper_sizes_each_image_by_how_far_apart_its_pads_show():
    scale = GripperScale()
    scale.update(pair(_gripper_view(41.5), _gripper_view(83.0)), 83.0)  # 75 mm open + 8 mm
    assert scale.px_per_mm == pytest.approx((0.5, 1.0))
    # 5 px in the left image is 10 mm there, 6 px in the right is 6 mm: 8 mm on average.
    assert reaching_error_mm([100.0, 100.0, 100.0, 100.0], [103.0, 104.0, 100.0, 106.0],
                             scale.px_per_mm) == pytest.approx(8.0)
    # A sighting without both pads, or with no opening known, leaves the last scale.
    scale.update(pair(_gripper_view(None), _gripper_view(60.0)), 83.0)
    scale.update(pair(_gripper_view(30.0), _gripper_view(60.0)), None)
    assert scale.px_per_mm == pytest.approx((0.5, 1.0))
    # A lens of another focal length is measured afresh at the next sighting.
    scale.update(pair(_gripper_view(49.8), _gripper_view(99.6)), 83.0)
    assert scale.px_per_mm == pytest.approx((0.6, 1.2))


class PressedBase(VirtualBase):
    """A platform pressed flat on the table edge: a turn is ended by the bumper after
    ``first_turn_deg``, and every turn back from there is ended at once, until the platform
    has backed away from the edge (a straight move backwards); then it turns freely."""

    def __init__(self, first_turn_deg: float) -> None:
        super().__init__()
        self.first_turn_deg, self.pressed, self.backed_mm = first_turn_deg, False, 0.0
        self.turns: list[float] = []

    def _turn(self, angle_deg: float, speed_deg_s: float | None, wait: bool) -> None:
        self.turns.append(angle_deg)
        if not self.pressed and self.backed_mm == 0.0:
            self.pressed = True
            super()._turn(math.copysign(self.first_turn_deg, angle_deg), speed_deg_s, wait)
        elif not self.pressed:
            super()._turn(angle_deg, speed_deg_s, wait)
            return
        self.fault_stop("bumper")
        raise DeviceError("virtual base", 4, "TURN ended by fault: bumper", faults=("bumper",))

    def _move(self, distance_mm: float, speed_mm_s: float | None, wait: bool) -> None:
        super()._move(distance_mm, speed_mm_s, wait)
        if distance_mm < 0:
            self.pressed, self.backed_mm = False, self.backed_mm - distance_mm


def test_a_navigation_turn_whose_turn_back_meets_the_table_too_backs_away_and_finishes_the_turn():
    """Seed 8 with a 10 mm navigation back-off: the turn stopped by the bumper, then three turn-backs
    each stopped at once, and the dock ended as a device fault. Backing straight away frees it."""
    from types import SimpleNamespace

    from noviced.master import Controller
    from noviced.robot import NavigationConfig

    base = PressedBase(first_turn_deg=30.0)
    steps: list[str] = []
    try:
        controller = Controller.__new__(Controller)  # only the navigation's turn is exercised
        controller.navigation = NavigationConfig()
        controller.robot = SimpleNamespace(base=base)  # type: ignore[assignment]
        controller._nav_turn(90.0, lambda r: steps.append(r.reason))
        assert math.degrees(base.odometry().heading_rad) == pytest.approx(90.0, abs=0.2)
        assert base.backed_mm == pytest.approx(NavigationConfig().bumper_backoff_mm)
        assert len(base.turns) == 1 + 3 + 1, base.turns  # the turn, three turn-backs, the rest of the turn
        assert steps == ["bumper touched the table during the navigation turn; backed off"]
    finally:
        base.close()
