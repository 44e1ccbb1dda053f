"""Decisions of the master controller that need no rig: which way round the table."""

from __future__ import annotations

from noviced.master import _nearer_corner, _target_offset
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
