"""Decisions of the master controller that need no rig: which way round the table, which way
to turn for a target one camera has lost."""

from __future__ import annotations

from noviced.master import _nearer_corner, _target_offset
from noviced.skills import Skills, TargetDisparity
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
