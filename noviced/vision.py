"""NOVICE's vision: the per-image features the learned controller sees, and nothing more.

This module owns the mapping from one BGR camera image to the paper's image
symbols (section 3.1): the gripper position G, the target position T, the table
edge's height E_Y at the image's horizontal centre M_X and its slope S. It
knows nothing of the cameras' or the arm's geometry: everything it reports is
a pixel position in OpenCV's convention (the centre of pixel (0, 0) is (0, 0),
u to the right, v down).

The scene provides three low-level cues in distinct colours; other things in the room may
share or neighbour them, so each cue is also told by its shape (``VisionConfig``: a target is a
compact blob of bounded size, pads are small compact blobs in a plausible pair, an edge band is a
long straight band across the image, no steeper than ``max_edge_slope``). ``VisionConfig`` is
the configuration file's ``[vision]`` section itself (every threshold a key):

* the target is a red object: T is the centroid (image moments) of its red pixels;
* the gripper carries a green pad on each finger tip and the grasp point lies
  midway between them: G is the midpoint of the two pads' centres, each found
  from its outline to sub-pixel (the finger hides the top of its pad, so a pad's
  centroid lies below its centre);
* each highlighted table edge carries a yellow band on its outer face whose top
  boundary is the edge line: E_Y is that boundary's row at M_X = (width - 1) / 2
  and S = dv/du its slope. Of several bands, E_Y and S are the lowest one's
  that crosses the centre column (the nearest edge). When no band crosses it,
  E_Y is absent but S is the biggest band's (most pixels: usually the nearest
  edge, seen face on), still a fair measure for paralleling. A band running out
  of the image is not "cut": a line fit over the columns seen is not biased.

A feature that is not seen, is cut by the image border (its centroid would be
biased) or is ambiguous is reported absent, with the reason in
``ImageFeatures.absent``; it is never guessed. In particular a single green blob
is not taken for G by default: a closed gripper's merged pads and a lone pad
whose twin is hidden look alike. What cannot be told from the image is not
flagged: a target partly hidden by a finger closing on it has its visible
centroid reported (up to ~6 px off on the rig); take T before the fingers close.

Speed: a coarse pass (HSV of every ``coarse_step``-th pixel in each direction,
thresholded per cue) finds where each cue may be; full-resolution HSV,
thresholds, a median clean-up, connected components and moments then run only
inside those regions. Any blob at least ``coarse_step`` pixels wide and tall is
found by the coarse pass; a region whose blob reaches its side is grown until it
holds the whole blob.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, overload

import cv2
import numpy as np

from drivers.interfaces import StereoFrame
from drivers.spec import (
    INVALID,
    Bool,
    Choice,
    Number,
    Problems,
    Spec,
    integer,
    join,
    key,
    num,
    number,
    shown,
    wrong_type,
)

log = logging.getLogger(__name__)

# Feature names used as keys of ImageFeatures.absent.
GRIPPER = "gripper"
TARGET = "target"
EDGE_Y = "edge_y"
EDGE_SLOPE = "edge_slope"
FEATURE_NAMES = (GRIPPER, TARGET, EDGE_Y, EDGE_SLOPE)

# Reasons for an absent feature (ambiguity: see ambiguous()).
NOT_SEEN = "not seen"
CUT_BY_BORDER = "cut by the border"
ONE_PAD = "one pad blob: the other pad hidden, or both together"
GRIPPER_POINTS = ("outline", "midpoint", "union")
NO_BAND_AT_CENTRE = "no edge band crosses the centre column"
OCCLUDED_AT_CENTRE = "edge band occluded at the centre column"


def ambiguous(blobs: int, detail: str = "") -> str:
    """The reason given for an ambiguous feature: 'ambiguous: 2 blobs' (plus a detail)."""
    return f"ambiguous: {blobs} blobs" + (f" ({detail})" if detail else "")


@dataclass(frozen=True)
class HsvRange:
    """An OpenCV HSV box (H 0..179, S and V 0..255). A hue range whose lower bound exceeds its
    upper bound wraps through 180 (red: 176..6 means 176..179 or 0..6)."""

    lower: tuple[int, int, int]
    upper: tuple[int, int, int]

    def mask(self, hsv: np.ndarray) -> np.ndarray:
        """255 where a pixel of ``hsv`` lies in the box, else 0."""
        (h0, s0, v0), (h1, s1, v1) = self.lower, self.upper
        if h0 <= h1:
            return cv2.inRange(hsv, (h0, s0, v0), (h1, s1, v1))
        return cv2.bitwise_or(cv2.inRange(hsv, (h0, s0, v0), (179, s1, v1)),
                              cv2.inRange(hsv, (0, s0, v0), (h1, s1, v1)))


@dataclass(frozen=True)
class _Hsv(Spec):
    """[H, S, V] integers in OpenCV's HSV ranges (H 0..179, S and V 0..255)."""

    type_text = "[int, int, int]"

    def range_text(self) -> str:
        return "H 0..179, S 0..255, V 0..255"

    def parse(self, key: str, value: object, problems: Problems) -> Any:
        if (not isinstance(value, (list, tuple)) or len(value) != 3
                or any(isinstance(v, bool) or not isinstance(v, int) for v in value)):
            problems.add(key, wrong_type("[H, S, V]: three integers", value))
            return INVALID
        h, s, v = value
        if not (0 <= h <= 179 and 0 <= s <= 255 and 0 <= v <= 255):
            problems.add(key, f"{shown(value)} is out of range {self.range_text()}")
            return INVALID
        return (h, s, v)


@dataclass(frozen=True)
class _OddInt(Number):
    """An odd integer (a filter's aperture)."""

    def range_text(self) -> str:
        return f"odd, {super().range_text()}"

    def parse(self, key: str, value: object, problems: Problems) -> Any:
        parsed = super().parse(key, value, problems)
        if parsed is not INVALID and parsed % 2 == 0:
            problems.add(key, f"{shown(value)} is even; an odd aperture is needed")
            return INVALID
        return parsed


def _hsv(default: tuple[int, int, int], doc: str) -> Any:
    return key(default, _Hsv(), doc)


CUES = ("target", "gripper", "edge", "target_fringe")  # the colour ranges: <cue>_hsv_low / _high


@dataclass(frozen=True)
class VisionConfig:
    """Thresholds of the vision (``[vision]``: each field is a key), with defaults tuned on the
    rig's rendered images. Each colour range is two keys, ``<cue>_hsv_low`` and
    ``<cue>_hsv_high``; the ``<cue>_hsv`` properties give it as an :class:`HsvRange`.

    The rig's cue colours (simrig.world TARGET_RGBA, MARKER_RGBA, EDGE_RGBA) measure, with
    flat/diffuse shading and 2 grey levels of noise: target H 0..2 / 178..179, S >= 214,
    V >= 133; pads H 56..67, S >= 120, V >= 49; band H 22..28, S >= 138 (mixed boundary
    pixels), V >= 128. The nearest other colour is the table top's: H 8..25, S <= 140.
    On the realistic rig (per-scene light, camera gains and white balance, JPEG) the target's
    pixels measure H 178..185 in 5..95 % of 420 views (180 + H below 90), the crimson locker
    H 170..174: a lower bound of 172 let the locker's pixels form target-like blobs (seed 125:
    'ambiguous: 2 blobs' in every look from one place); 176 keeps them out.
    """

    target_hsv_low: tuple[int, int, int] = _hsv((176, 150, 50), "target (red) colour, lower [H, S, V]; H above "
                                                "high wraps through 180")
    target_hsv_high: tuple[int, int, int] = _hsv((6, 255, 255), "target colour, upper [H, S, V]")
    gripper_hsv_low: tuple[int, int, int] = _hsv((45, 100, 40), "finger pads (green), lower [H, S, V]")
    gripper_hsv_high: tuple[int, int, int] = _hsv((74, 255, 255), "finger pads, upper [H, S, V]")
    edge_hsv_low: tuple[int, int, int] = _hsv((20, 150, 60), "table edge band (yellow), lower [H, S, V]")
    edge_hsv_high: tuple[int, int, int] = _hsv((34, 255, 255), "edge band, upper [H, S, V]")
    # A median (majority) filter of this aperture on each mask removes isolated noise pixels
    # and fills pinholes without shifting a blob's centroid; 1 disables it.
    cleanup_aperture_px: int = key(3, _OddInt(True, 1, 15), "majority filter on each colour mask; 1: none", "px")
    # Coarse pass sampling step; 1 skips the coarse pass and examines every pixel.
    coarse_step: int = key(4, integer(1, 32), "coarse pass: every n-th pixel each way shows where a cue may be (any "
                           "blob n pixels wide and tall is found); 1: every pixel, no coarse pass", "px")
    # How far beyond a coarse hit's sampling cell the full-resolution search extends.
    search_margin_px: int = key(3, integer(0, 64), "full-resolution search this far beyond a coarse hit's cell", "px")
    # A blob whose bounding box comes this close to the image border is cut by it.
    border_margin_px: int = key(1, integer(0, 64), "a blob this close to the image border is cut by it (its "
                                "feature reported absent)", "px")
    # Target. Red blobs smaller than min_target_area_px are noise; blobs within
    # target_merge_gap_px of each other (bounding boxes) are one target split by an occluder
    # (a finger in front of it); a second cluster at least ambiguity_area_ratio of the
    # largest one's area makes the target ambiguous (a smaller one is ignored).
    min_target_area_px: int = key(12, integer(1, 10000), "smaller red blobs are noise", "px")
    # A target is a compact blob of bounded size: a red cluster covering more than
    # max_target_area_frac of the image (1500 px of a 256 x 240 one), longer than
    # max_target_aspect times its width (either way) or filling less than min_target_fill
    # of its bounding box is another red thing (a bin, a cabinet, a poster),
    # not the target, and is ignored.
    max_target_area_frac: float = key(0.025, number(0.0, 1.0, lo_open=True),
                                      "a red cluster covering more of the image is not the target", "of image")
    max_target_aspect: float = key(2.5, number(1.0, 20.0), "a red cluster longer than this times its width is "
                                   "not the target")
    min_target_fill: float = key(0.35, number(0.0, 1.0), "a red cluster filling less of its bounding box is not "
                                 "the target")
    target_merge_gap_px: int = key(6, integer(0, 50), "red blobs this close are one target split by an occluder",
                                   "px")
    # Colour fringes. Where a saturated thing of a hue just beside the target's meets
    # something else (a crimson locker's foot on the brown table top, an orange cup's rim),
    # JPEG's chroma subsampling and the renderer's (or a lens's) blur leave a seam of mixed
    # pixels that fall in the target's range: a compact red speck. A red cluster whose
    # surroundings (a ring fringe_ring_px wide, fringe_gap_px off its bounding box, past its
    # own mixed boundary pixels) are more than max_fringe_fraction pixels of that neighbouring
    # colour (target_fringe_hsv, less the target's own range) is such a seam and is ignored,
    # if it is no bigger than max_fringe_area_px: the seams measured on the rig cover 12-39 px
    # (ring 26-96 % of those colours), while a target seen beside the orange cup covers 86 px
    # and more (ring 27-31 %). A target seen against the table top or the floor has none of
    # it round it (its own boundary, mixed with the table, is less saturated); a sliver of one
    # mostly hidden behind the cup is lost (its centroid would be biased anyway).
    # max_fringe_fraction 1 disables the rule.
    target_fringe_hsv_low: tuple[int, int, int] = _hsv(
        (150, 170, 30),
        "colours beside the target's (crimson, orange), lower [H, S, V]: a red cluster ringed by them is a seam "
        "of mixed pixels")
    target_fringe_hsv_high: tuple[int, int, int] = _hsv((22, 255, 255), "colours beside the target's, upper "
                                                        "[H, S, V]")
    max_fringe_fraction: float = key(0.25, number(0.0, 1.0), "a red cluster whose surrounding ring is more than "
                                     "this of target_fringe colours is not the target; 1: rule off", "of ring")
    max_fringe_area_px: int = key(50, integer(0, 10000), "the target_fringe rule judges red clusters up to this "
                                  "size only (a bigger one beside the cup is the target)", "px")
    fringe_gap_px: int = key(2, integer(0, 50), "that ring starts this far off the cluster's bounding box (past "
                             "its own mixed boundary pixels)", "px")
    fringe_ring_px: int = key(3, integer(1, 50), "width of that ring", "px")
    ambiguity_area_ratio: float = key(0.3, number(0.0, 1.0, lo_open=True),
                                      "a second target-like cluster this big (of the largest) makes T ambiguous")
    # Gripper. Green blobs smaller than min_pad_area_px are noise. The rig's pads show dark
    # speckle where the finger's face shows through them, splitting a pad: a closing of
    # pad_closing_px (ellipse) and merging blobs within pad_merge_gap_px join the fragments.
    # A cluster smaller than the biggest one by more than max_pad_area_ratio is no pad (a
    # leftover fragment, or a mixed-colour speck on a JPEG-compressed edge of something teal or
    # olive: the two pads of one gripper are alike in size) and is not counted; more than two
    # pads are ambiguous. Two pads are
    # plausible when their centroids lie between min_ and max_pad_separation times the square
    # root of the larger pad's area apart (both scale alike with distance; the fragments of
    # one pad lie closer, two unrelated green things farther).
    min_pad_area_px: int = key(4, integer(1, 10000), "smaller green blobs are noise", "px")
    # A green cluster (fragments joined) smaller than min_pad_px is no pad: a finger pad in the
    # controller's workspace covers 108 px or more of a 256 x 240 image (median 162, measured on
    # the rig over random postures in the reaching bounds), while the seams of mixed pixels along a teal
    # book's edge, which JPEG and blur put in the pads' range, cover 4-21.
    min_pad_px: int = key(30, integer(1, 10000), "a green cluster (fragments joined) smaller than this is no pad "
                          "(a colour seam along a teal edge)", "px")
    # A green cluster covering more than max_pad_area_frac of the image is no finger pad (a
    # book, a plant) and is ignored; a pad seen from the arm's working distance covers 100-200
    # pixels of a 256 x 240 image (the limit, 0.0065, is 400 of them).
    max_pad_area_frac: float = key(0.0065, number(0.0, 1.0, lo_open=True),
                                   "a green cluster covering more of the image is no finger pad", "of image")
    # A finger pad is compact: over 1270 views of pads on the rig (random postures in the reaching
    # bounds, gripper open and closed, and docks on 20 scenes) a pad's cluster filled 0.58 of its
    # bounding box at least (1 % of them below 0.63) and was at most 3.2 times longer than wide
    # (1 % above 2.5). Colour seams along a teal book's edges are pad-sized but thin or L-shaped:
    # at seed 12 a 19 x 5 px seam filling 0.44 of its box, beside two pads, made the gripper
    # "ambiguous: 3 blobs" in every look from one place. A sparser or longer cluster is no pad.
    min_pad_fill: float = key(0.5, number(0.0, 1.0), "a green cluster filling less of its bounding box is no pad "
                              "(a thin or L-shaped colour seam along a book's edges)", "of box")
    max_pad_aspect: float = key(3.5, number(1.0, 100.0), "a green cluster longer than this times its width is no "
                                "pad (a seam along an edge)")
    pad_closing_px: int = key(5, _OddInt(True, 1, 15), "closing that joins a pad's fragments; 1: none", "px")
    pad_merge_gap_px: int = key(2, integer(0, 50), "green blobs this close are fragments of one pad", "px")
    min_pad_separation: float = key(1.0, number(0.0, 100.0),
                                    "two pads at least this far apart, in sqrt(pad area); below max_pad_separation")
    max_pad_separation: float = key(12.0, number(0.0, 100.0, lo_open=True),
                                    "two pads at most this far apart, in sqrt(pad area)")
    max_pad_area_ratio: float = key(4.0, number(1.0, 100.0),
                                    "a green cluster smaller than the biggest by more than this is no pad")
    # One green blob is both pads together (a closed gripper) or a lone pad whose twin is
    # hidden behind the forearm or the near finger; the two look alike (measured on the rig:
    # a lone pad taken for G is 13-28 px off), so by default a lone blob is reported absent.
    # True accepts it as G (the blob's centroid): for a gripper known to be closed.
    single_pad_blob: bool = key(False, Bool(), "a lone green blob is G (its centroid): for a gripper known to be "
                                "closed; false: absent (a lone pad taken for G is 13-28 px off on the rig)")
    # G from two pads, midway between their centres. "outline": each pad's centre from its
    # outline (see _pad_centre: the finger hides the top of a pad on a finger tip, which puts
    # its green's centroid below its centre, 1.1 px on average over 218 pads of a training
    # sweep on the rig, against 0.3 px from the outline); "midpoint": the pads' centroids;
    # "union": the centroid of all their pixels (pulled towards the bigger pad: up to 9 px).
    gripper_point: str = key("outline", Choice(GRIPPER_POINTS),
                             "G from two pads: midway between their centres found from their outlines, "
                             "between their centroids (midpoint), or the centroid of their union (union)")
    # Edge. The band's top boundary is measured, at full vertical resolution, in the image's
    # columns that are multiples of edge_column_step. A band piece spans min_edge_columns
    # columns at least. A column whose top boundary lies more than edge_outlier_px below the
    # band's line is occluded there (something in front hides the band's top); more than that
    # above it, it belongs to another edge meeting this one at a corner. Pieces whose lines
    # agree within edge_merge_px are one band cut by an occluder. E_Y is fitted, refined to
    # sub-pixel, over the measured columns within edge_window_px of M_X; it needs one of them
    # within a column step of M_X and 2 x min_edge_side_columns in all (else the band is hidden
    # at the centre column and E_Y would be a guess).
    # A table edge seen by a robot facing the table runs across the image: a yellow band
    # steeper than max_edge_slope (|dv/du|) is something else (tape on the floor running
    # towards the robot, a pole) and is ignored.
    max_edge_slope: float = key(1.2, number(0.0, 100.0, lo_open=True),
                                "a yellow band steeper than this (abs dv/du) is not a table edge", "rows/col")
    edge_column_step: int = key(4, integer(1, 64), "the band's top boundary is measured in every n-th column", "px")
    min_edge_columns: int = key(12, integer(2, 4096), "shortest edge band", "px")
    edge_outlier_px: float = key(2.0, number(0.1, 50.0),
                                 "band columns farther than this off its line are occluded or another edge", "px")
    edge_merge_px: float = key(2.5, number(0.0, 50.0), "band pieces whose lines agree within this are one band cut "
                               "by an occluder", "px")
    edge_window_px: int = key(20, integer(1, 4096), "E_Y is fitted over the measured columns within this of M_X",
                              "px")
    min_edge_side_columns: int = key(2, integer(1, 100), "E_Y needs a measured column within a column step of M_X "
                                     "and twice this many within edge_window_px (else it would be a guess)")
    # At a corner, the band meeting the middle one that is flatter by corner_slope_margin
    # (|dv/du|) and spans min_facing_edge_columns is the edge the robot faces; its E_Y at M_X
    # is extrapolated over at most max_edge_extrapolation_px beyond its end. (Where a band's
    # top rounds into the corner, a piece of a dozen columns can split off, flatter: seed 8.)
    corner_slope_margin: float = key(0.2, number(0.0, 10.0),
                                     "at a table corner, the band meeting the middle one and flatter by this "
                                     "(abs dv/du) is the edge faced", "rows/col")
    min_facing_edge_columns: int = key(36, integer(0, 4096),
                                       "the band faced at a table corner spans at least this many columns (a piece "
                                       "split off where a band's top rounds into the corner is shorter)", "px")
    max_edge_extrapolation_px: float = key(40.0, number(0.0, 4096.0),
                                           "the faced edge's E_Y is its line extrapolated at most this far to M_X",
                                           "px")

    @property
    def target_hsv(self) -> HsvRange:
        return HsvRange(self.target_hsv_low, self.target_hsv_high)

    @property
    def gripper_hsv(self) -> HsvRange:
        return HsvRange(self.gripper_hsv_low, self.gripper_hsv_high)

    @property
    def edge_hsv(self) -> HsvRange:
        return HsvRange(self.edge_hsv_low, self.edge_hsv_high)

    @property
    def target_fringe_hsv(self) -> HsvRange:
        return HsvRange(self.target_fringe_hsv_low, self.target_fringe_hsv_high)

    def with_colours(self, **ranges: HsvRange) -> VisionConfig:
        """This configuration with the colour ranges of some cues replaced
        (``with_colours(target=HsvRange(...))``; the cues are :data:`CUES`)."""
        unknown = set(ranges) - set(CUES)
        if unknown:
            raise ValueError(f"unknown cues {sorted(unknown)}; known: {', '.join(CUES)}")
        changes: dict[str, tuple[int, int, int]] = {}
        for cue, colour in ranges.items():
            changes[f"{cue}_hsv_low"], changes[f"{cue}_hsv_high"] = colour.lower, colour.upper
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def validate(self, prefix: str, problems: Problems) -> None:
        """Checks across the section's keys (the spec toolkit's hook; each only when its keys
        parsed): the pads' separations in order; no range's S or V above its upper end (the hue
        may wrap: red's 176..6)."""
        low_key, high_key = join(prefix, "min_pad_separation"), join(prefix, "max_pad_separation")
        if problems.usable(low_key, high_key) and not self.min_pad_separation < self.max_pad_separation:
            problems.add(low_key, f"{num(self.min_pad_separation)} must be below {high_key} "
                                  f"({num(self.max_pad_separation)})")
        for cue in CUES:
            low_key, high_key = join(prefix, f"{cue}_hsv_low"), join(prefix, f"{cue}_hsv_high")
            low, high = getattr(self, f"{cue}_hsv_low"), getattr(self, f"{cue}_hsv_high")
            if problems.usable(low_key, high_key) and not (low[1] <= high[1] and low[2] <= high[2]):
                problems.add(low_key, f"{shown(list(low))}: S and V must not exceed {high_key}'s {shown(list(high))}")

    def __post_init__(self) -> None:
        if self.coarse_step < 1 or self.edge_column_step < 1:
            raise ValueError("coarse_step and edge_column_step must be >= 1")
        for name in ("cleanup_aperture_px", "pad_closing_px"):
            value = getattr(self, name)
            if value < 1 or value % 2 == 0:
                raise ValueError(f"{name} must be an odd number >= 1, got {value}")
        if self.min_edge_side_columns < 1 or self.min_edge_columns < 2:
            raise ValueError("min_edge_columns must be >= 2 and min_edge_side_columns >= 1")
        if not (0.0 < self.max_target_area_frac <= 1.0 and 0.0 < self.max_pad_area_frac <= 1.0):
            raise ValueError("max_target_area_frac and max_pad_area_frac must be in (0, 1]")
        if self.max_pad_area_ratio < 1.0:
            raise ValueError("max_pad_area_ratio must be >= 1")
        if self.max_target_aspect < 1.0 or not 0.0 <= self.min_target_fill <= 1.0 or self.max_edge_slope <= 0.0:
            raise ValueError("max_target_aspect must be >= 1, min_target_fill in 0..1, max_edge_slope > 0")
        if not 0.0 <= self.max_fringe_fraction <= 1.0 or self.fringe_ring_px < 1 or self.fringe_gap_px < 0 \
                or self.max_fringe_area_px < 0:
            raise ValueError("max_fringe_fraction must be in 0..1, fringe_ring_px >= 1 and fringe_gap_px >= 0")
        if self.gripper_point not in GRIPPER_POINTS:
            raise ValueError(f"gripper_point must be one of {', '.join(GRIPPER_POINTS)}, got {self.gripper_point!r}")


@dataclass(frozen=True)
class ImageFeatures:
    """What one image shows. A feature is None when absent, and ``absent`` says why."""

    gripper: tuple[float, float] | None  # G (u, v) sub-pixel, OpenCV convention
    target: tuple[float, float] | None  # T (u, v)
    edge_y: float | None  # E_Y: row of the edge line at M_X
    edge_slope: float | None  # S = dv/du
    width: int
    height: int
    absent: dict[str, str] = field(default_factory=dict)  # feature name -> why it is absent
    # Columns (first, last) over which the edge band giving E_Y is seen: a band ending
    # inside the image, not at its border, ends at a table corner (or behind an occluder).
    edge_span: tuple[float, float] | None = None
    # How far apart the two pads' centroids are (px) when G comes from two pads: the gripper's
    # opening as this image shows it at the gripper's depth, which gives pixels a size there.
    pad_span_px: float | None = None

    @property
    def centre_x(self) -> float:
        """M_X, the image's horizontal centre in OpenCV pixel-centre coordinates."""
        return (self.width - 1) / 2.0


@dataclass(frozen=True)
class StereoFeatures:
    left: ImageFeatures
    right: ImageFeatures
    capture_time: float  # the later of the two frames' capture times


# -- internals -----------------------------------------------------------------------------------
Rect = tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive ends), image coordinates
# 16-bit labels are several times faster than 32-bit ones; with 8-connectivity at most a
# quarter of a region's pixels can be separate components, so they suffice up to this size.
_MAX_16BIT_LABEL_PIXELS = 4 * 65535


@dataclass
class _Blob:
    """A set of pixels: area, centroid and inclusive bounding box, in image coordinates."""

    area: float
    u: float
    v: float
    x0: int
    y0: int
    x1: int
    y1: int

    def gap(self, other: _Blob) -> int:
        """Pixels between the two bounding boxes (Chebyshev; 0 when they touch or overlap)."""
        return max(other.x0 - self.x1 - 1, self.x0 - other.x1 - 1, other.y0 - self.y1 - 1, self.y0 - other.y1 - 1, 0)

    def absorb(self, other: _Blob) -> None:
        total = self.area + other.area
        self.u = (self.u * self.area + other.u * other.area) / total
        self.v = (self.v * self.area + other.v * other.area) / total
        self.area = total
        self.x0, self.y0 = min(self.x0, other.x0), min(self.y0, other.y0)
        self.x1, self.y1 = max(self.x1, other.x1), max(self.y1, other.y1)

    def touches_border(self, width: int, height: int, margin: int) -> bool:
        return self.x0 < margin or self.y0 < margin or self.x1 > width - 1 - margin or self.y1 > height - 1 - margin


@dataclass
class _Region:
    """Connected components of one cue inside one rectangle."""

    rect: Rect
    labels: np.ndarray
    stats: np.ndarray
    centroids: np.ndarray
    first_column: int  # the image column of label column 0 (columns step column_step apart)


@dataclass
class _Band:
    """One yellow edge band: the samples of its top boundary that lie on its line (one per
    column, sorted by column; v is the pixel edge above the first band row) and that line."""

    u: np.ndarray
    v: np.ndarray
    area: float  # pixels
    intercept: float
    slope: float

    @overload
    def at(self, u: float) -> float: ...
    @overload
    def at(self, u: np.ndarray) -> np.ndarray: ...
    def at(self, u: float | np.ndarray) -> float | np.ndarray:
        return self.intercept + self.slope * u


def _cluster(blobs: list[_Blob], gap_px: int, accept: Callable[[_Blob], bool] | None = None) -> list[_Blob]:
    """Merge blobs whose bounding boxes are within ``gap_px`` of each other (and, given
    ``accept``, whose union it accepts: a target next to another red thing in the image stays
    apart from it); largest first."""
    clusters = [_Blob(b.area, b.u, b.v, b.x0, b.y0, b.x1, b.y1) for b in blobs]
    merged = True
    while merged and len(clusters) > 1:
        merged = False
        for i in range(len(clusters)):
            for j in range(i + 1, len(clusters)):
                if clusters[i].gap(clusters[j]) <= gap_px:
                    if accept is not None:
                        union = _Blob(**vars(clusters[i]))
                        union.absorb(clusters[j])
                        if not accept(union):
                            continue
                    clusters[i].absorb(clusters.pop(j))
                    merged = True
                    break
            if merged:
                break
    return sorted(clusters, key=lambda b: -b.area)


def _overlap(a: Rect, b: Rect) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _merge_rects(rects: Iterable[Rect]) -> list[Rect]:
    """Unite overlapping rectangles until the remaining ones are pairwise disjoint."""
    out = list(rects)
    merged = True
    while merged and len(out) > 1:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if _overlap(a, b):
                    out[i] = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                    out.pop(j)
                    merged = True
                    break
            if merged:
                break
    return out


def _least_squares(u: np.ndarray, v: np.ndarray) -> tuple[float, float] | None:
    """Line v = a + b u through the samples, or None if their columns do not spread."""
    n = len(u)
    su, sv = float(u.sum()), float(v.sum())
    suu, suv = float(u @ u), float(u @ v)
    spread = n * suu - su * su
    if n < 2 or spread <= 1e-9 * max(1.0, n * suu):
        return None
    b = (n * suv - su * sv) / spread
    return (sv - b * su) / n, b


def _robust_line(u: np.ndarray, v: np.ndarray, tolerance: float) -> tuple[float, float, np.ndarray]:
    """Line through most samples (u sorted), with the mask of those within ``tolerance`` of it.

    When least squares through all samples leaves none farther than ``tolerance`` (the usual
    case) that is the line. Otherwise: the median slope of pairs half the samples apart and
    the median intercept (robust to a large minority of outliers, such as columns where
    something in front hides the band's top), refined by least squares on the samples near it."""
    line = _least_squares(u, v)
    if line is not None:
        inliers = np.abs(v - (line[0] + line[1] * u)) <= tolerance
        if inliers.all():
            return line[0], line[1], inliers
    n = len(u)
    half = n // 2
    du = u[half:2 * half] - u[:half]
    usable = du > 0  # pieces joined by _join may share a column
    slopes = (v[half:2 * half] - v[:half])[usable] / du[usable]
    b = float(np.partition(slopes, len(slopes) // 2)[len(slopes) // 2]) if len(slopes) else 0.0
    offsets = v - b * u
    a = float(np.partition(offsets, n // 2)[n // 2])
    inliers = np.abs(offsets - a) <= tolerance
    line = _least_squares(u[inliers], v[inliers])
    if line is not None:
        a, b = line
        inliers = np.abs(v - (a + b * u)) <= tolerance
    return a, b, inliers


def _crossing(profile: np.ndarray, level: float, below: int) -> float:
    """Where ``profile`` crosses ``level`` between samples ``below`` and ``below + 1``."""
    a, b = float(profile[below]), float(profile[below + 1])
    return below + (level - a) / (b - a) if b != a else below + 0.5


@dataclass(frozen=True)
class _PadOutline:
    """A pad's centre and the columns its outline spans (sub-pixel), in image coordinates."""

    u: float
    v: float
    left: float
    right: float

    @property
    def width(self) -> float:
        return self.right - self.left


# Twin pads show alike in width (within 0.83..1.2 of each other in 95 % of 460 rig views);
# one under this share of its twin's width has lost a side to something in front of it.
_CUT_PAD_WIDTH = 0.8


def _whole_width(pad: _PadOutline, twin: _PadOutline) -> _PadOutline:
    """``pad``, its centre put half its twin's width from its side that faces the twin when it
    shows under ``_CUT_PAD_WIDTH`` of the twin's width.

    Seen past the arm or the other finger, a pad loses its side away from its twin (over 460
    pads on the rig, 31 of the 44 whose centre was more than 0.5 px off showed under 0.8 of
    their twin's width, and all but two of those had moved towards the twin, by 1.3-3.7 px);
    the side towards the twin is then still the pad's own edge."""
    if pad.width >= _CUT_PAD_WIDTH * twin.width:
        return pad
    if twin.u > pad.u:
        return _PadOutline(pad.right - twin.width / 2.0, pad.v, pad.right - twin.width, pad.right)
    return _PadOutline(pad.left + twin.width / 2.0, pad.v, pad.left, pad.left + twin.width)


# A column at a pad's very end covers the pad only in part, and its middle jitters from look to
# look: the lines through the middles leave out the outermost one at each end (on the rig the
# reaching error's spread between looks of a still scene fell from 0.15 to 0.09 px).
_PAD_EDGE_COLUMNS_LEFT_OUT = 1


def _pad_centre(image: np.ndarray, pad: _Blob, colour: HsvRange) -> _PadOutline:
    """A finger pad's centre from its outline, sub-pixel, or its centroid where the outline is too small.

    A pad wraps a finger's tip, so the finger hides the pad's face towards the palm and what
    shows is the pad's silhouette less that face: its centroid lies off the centre, away from
    the finger. The outline still has the silhouette's two ends across the image (the pad's
    outermost edges, seen whole) and, at each end, the middle of the pad's height there. For a
    box those two points are the ends of a diagonal through its centre, so the centre is their
    midpoint. Measured on the pad's green excess (G - max(B, R): linear in how much of a pixel
    the pad covers, so edges are placed at half the pad's own level, not where an HSV
    threshold cuts a blurred rim): each column's top and bottom crossing, the middle of each
    column, a line through the middles of each half of the columns taken to its end."""
    height, width = image.shape[:2]
    x0, y0 = max(0, pad.x0 - 2), max(0, pad.y0 - 2)
    x1, y1 = min(width, pad.x1 + 3), min(height, pad.y1 + 3)
    roi = image[y0:y1, x0:x1].astype(np.float32)
    excess = np.clip(roi[:, :, 1] - np.maximum(roi[:, :, 0], roi[:, :, 2]), 0.0, None)
    green = colour.mask(cv2.cvtColor(image[y0:y1, x0:x1], cv2.COLOR_BGR2HSV)) > 0
    level = 0.5 * float(np.median(excess[green])) if green.any() else 0.0
    inside = excess >= level
    columns = np.nonzero(inside.any(axis=0))[0]
    if level <= 0.0 or len(columns) < 4 or columns[-1] - columns[0] + 1 != len(columns):
        return _PadOutline(pad.u, pad.v, pad.x0 - 0.5, pad.x1 + 0.5)
    rows = np.arange(excess.shape[0])
    middles = np.empty(len(columns))
    for k, c in enumerate(columns):
        hits = rows[inside[:, c]]
        top, bottom = int(hits[0]), int(hits[-1])
        upper = _crossing(excess[:, c], level, top - 1) if top > 0 else top - 0.5
        lower = _crossing(excess[:, c], level, bottom) if bottom + 1 < len(rows) else bottom + 0.5
        middles[k] = (upper + lower) / 2.0
    peak = excess.max(axis=0)
    first, last = int(columns[0]), int(columns[-1])
    left = _crossing(peak, level, first - 1) if first > 0 else first - 0.5
    right = _crossing(peak, level, last) if last + 1 < len(peak) else last + 0.5
    half = len(columns) // 2
    u = columns.astype(float)
    trim = min(_PAD_EDGE_COLUMNS_LEFT_OUT, half - 2)
    at_left = _least_squares(u[trim:half], middles[trim:half])
    at_right = _least_squares(u[len(u) - half:len(u) - trim], middles[len(u) - half:len(u) - trim])
    if at_left is None or at_right is None:  # a guard: distinct columns always spread
        return _PadOutline(pad.u, pad.v, pad.x0 - 0.5, pad.x1 + 0.5)
    v = (at_left[0] + at_left[1] * left + at_right[0] + at_right[1] * right) / 2.0
    return _PadOutline(x0 + (left + right) / 2.0, y0 + float(v), x0 + left, x0 + right)


class Vision:
    """Extracts G, T, E_Y and S from BGR images. Keeps no state between images: thread-safe."""

    def __init__(self, config: VisionConfig | None = None) -> None:
        self.config = config or VisionConfig()
        size = self.config.pad_closing_px
        self._pad_kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))

    # -- public API ---------------------------------------------------------------------------
    def features(self, image: np.ndarray) -> ImageFeatures:
        """Features of one BGR uint8 image (height x width x 3, any size)."""
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError("vision needs a BGR uint8 image of shape (height, width, 3), got "
                             f"{getattr(image, 'dtype', type(image).__name__)} {getattr(image, 'shape', '')}")
        height, width = image.shape[:2]
        if height == 0 or width == 0:
            return ImageFeatures(None, None, None, None, width, height, {name: NOT_SEEN for name in FEATURE_NAMES})
        absent: dict[str, str] = {}
        regions = self._coarse_regions(image)
        target = self._target(image, regions[TARGET], absent)
        gripper, pad_span = self._gripper(image, regions[GRIPPER], absent)
        edge_y, edge_slope, edge_span = self._edge(image, regions[EDGE_Y], absent)
        if absent and log.isEnabledFor(logging.DEBUG):
            log.debug("%dx%d image: absent %s", width, height, absent)
        return ImageFeatures(gripper, target, edge_y, edge_slope, width, height, absent, edge_span, pad_span)

    def stereo(self, pair: StereoFrame) -> StereoFeatures:
        """Features of both images of a stereo pair."""
        return StereoFeatures(self.features(pair.left.image), self.features(pair.right.image),
                              max(pair.left.capture_time, pair.right.capture_time))

    def annotate(self, image: np.ndarray, features: ImageFeatures) -> np.ndarray:
        """A copy of ``image`` with G (magenta cross), T (cyan circle) and the edge line (blue,
        through (M_X, E_Y) with slope S) drawn at sub-pixel precision, and M_X ticked at the top."""
        out = image.copy()
        shift = 4  # cv2 draws sub-pixel positions given in fixed point, 1/16 pixel here
        scale = 1 << shift

        def fixed(u: float, v: float) -> tuple[int, int]:
            return int(round(u * scale)), int(round(v * scale))

        width = out.shape[1]
        mx = features.centre_x
        cv2.line(out, fixed(mx, 0), fixed(mx, 3), (255, 255, 255), 1, cv2.LINE_AA, shift)
        if features.edge_y is not None and features.edge_slope is not None:
            s = features.edge_slope
            ends = fixed(0.0, features.edge_y - s * mx), fixed(width - 1.0, features.edge_y + s * (width - 1 - mx))
            cv2.line(out, ends[0], ends[1], (255, 64, 0), 1, cv2.LINE_AA, shift)
        elif features.edge_y is not None:
            cv2.circle(out, fixed(mx, features.edge_y), 3 * scale, (255, 64, 0), 1, cv2.LINE_AA, shift)
        if features.target is not None:
            cv2.circle(out, fixed(*features.target), 5 * scale, (255, 255, 0), 1, cv2.LINE_AA, shift)
        if features.gripper is not None:
            u, v = features.gripper
            for du, dv in ((5, 0), (0, 5)):
                cv2.line(out, fixed(u - du, v - dv), fixed(u + du, v + dv), (255, 0, 255), 1, cv2.LINE_AA, shift)
        return out

    # -- coarse pass ---------------------------------------------------------------------------
    def _coarse_regions(self, image: np.ndarray) -> dict[str, list[Rect]]:
        """Full-resolution rectangles where each cue may be, from a subsampled image."""
        cfg = self.config
        height, width = image.shape[:2]
        cues = {TARGET: cfg.target_hsv, GRIPPER: cfg.gripper_hsv, EDGE_Y: cfg.edge_hsv}
        step = cfg.coarse_step
        small_w, small_h = width // step, height // step
        if step == 1 or small_w < 2 or small_h < 2:
            return {name: [(0, 0, width, height)] for name in cues}
        # Nearest-neighbour sampling: a cue pixel keeps its colour (averaging would dilute it).
        small = cv2.resize(image, (small_w, small_h), interpolation=cv2.INTER_NEAREST)
        hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)
        fx, fy = width / small_w, height / small_h
        pad = step + cfg.search_margin_px
        regions: dict[str, list[Rect]] = {}
        for name, colour in cues.items():
            mask = colour.mask(hsv)
            rects = []
            if cv2.countNonZero(mask):
                contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                for contour in contours:
                    x, y, w, h = cv2.boundingRect(contour)
                    # A band min_edge_columns wide spans at least that many // step samples:
                    # narrower hits (a far edge's broken hairline) are not worth a region.
                    if name == EDGE_Y and w < max(1, cfg.min_edge_columns // step - 1):
                        continue
                    rects.append((max(0, int(x * fx) - pad), max(0, int(y * fy) - pad),
                                  min(width, int(math.ceil((x + w) * fx)) + pad),
                                  min(height, int(math.ceil((y + h) * fy)) + pad)))
            regions[name] = _merge_rects(rects)
        return regions

    # -- full-resolution components --------------------------------------------------------------
    def _mask(self, pixels: np.ndarray, colour: HsvRange, closing: np.ndarray | None = None) -> np.ndarray:
        """The cue's pixels (255) among these, cleaned up (and closed with that kernel)."""
        mask = colour.mask(cv2.cvtColor(pixels, cv2.COLOR_BGR2HSV))
        aperture = self.config.cleanup_aperture_px
        if aperture > 1:
            # The median of a binary mask is a majority vote: a box average above half. Computed
            # so it is several times faster than cv2.medianBlur on small regions, same result.
            votes = cv2.blur(mask, (aperture, aperture), borderType=cv2.BORDER_REPLICATE)
            mask = cv2.threshold(votes, 127, 255, cv2.THRESH_BINARY)[1]
        if closing is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, closing)
        return mask

    def _regions(self, image: np.ndarray, rects: list[Rect], colour: HsvRange, closing: np.ndarray | None = None,
                 column_step: int = 1) -> list[_Region]:
        """Connected components of a cue in each rectangle. With a column_step, of the image's
        columns that are multiples of it only (the same columns in every rectangle): the labels
        and stats are then in those columns' units. A rectangle whose mask reaches one of its
        sides (other than the image's border) is grown on that side and united with any
        rectangle it then overlaps, until none does: its blob may continue beyond it."""
        height, width = image.shape[:2]
        grow = 4 * max(self.config.coarse_step, column_step)
        pending = list(rects)
        done: list[_Region] = []
        while pending:
            rect = pending.pop()
            x0, y0, x1, y1 = rect
            mask = self._mask(image[y0:y1, x0:x1], colour, closing)
            reach = (x0 > 0 and cv2.countNonZero(mask[:, 0]) > 0,
                     y0 > 0 and cv2.countNonZero(mask[0]) > 0,
                     x1 < width and cv2.countNonZero(mask[:, -1]) > 0,
                     y1 < height and cv2.countNonZero(mask[-1]) > 0)
            if not any(reach):
                first = x0 + (-x0) % column_step
                # Cheaper to threshold every column and keep some than to gather some first.
                sampled = mask if column_step == 1 else np.ascontiguousarray(mask[:, first - x0::column_step])
                if sampled.size == 0:
                    continue
                ltype = cv2.CV_16U if sampled.size <= _MAX_16BIT_LABEL_PIXELS else cv2.CV_32S
                _, labels, stats, centroids = cv2.connectedComponentsWithStatsWithAlgorithm(
                    sampled, 8, ltype, cv2.CCL_DEFAULT)
                done.append(_Region(rect, labels, stats, centroids, first))
                continue
            grown = (max(0, x0 - grow) if reach[0] else x0, max(0, y0 - grow) if reach[1] else y0,
                     min(width, x1 + grow) if reach[2] else x1, min(height, y1 + grow) if reach[3] else y1)
            # Rectangles the grown one now overlaps are redone as one.
            swallowed = [r for r in pending if _overlap(r, grown)] + [d.rect for d in done if _overlap(d.rect, grown)]
            pending = [r for r in pending if not _overlap(r, grown)]
            done = [d for d in done if not _overlap(d.rect, grown)]
            pending.append(_merge_rects([grown, *swallowed])[0] if swallowed else grown)
        return done

    @staticmethod
    def _blobs(regions: list[_Region], min_area: int) -> list[_Blob]:
        blobs = []
        for region in regions:
            x0, y0 = region.rect[:2]
            for k in range(1, len(region.stats)):
                bx, by, bw, bh, area = (int(s) for s in region.stats[k])
                if area >= min_area:
                    cu, cv = region.centroids[k]
                    blobs.append(_Blob(float(area), float(cu) + x0, float(cv) + y0,
                                       bx + x0, by + y0, bx + bw - 1 + x0, by + bh - 1 + y0))
        return blobs

    # -- target -------------------------------------------------------------------------------
    def _target(self, image: np.ndarray, rects: list[Rect], absent: dict[str, str]) -> tuple[float, float] | None:
        cfg = self.config
        height, width = image.shape[:2]
        blobs = self._blobs(self._regions(image, rects, cfg.target_hsv), cfg.min_target_area_px)
        # A blob too big, elongated or sparse to be the target is another red thing: dropped
        # before clustering, so it cannot swallow the target; blobs beside a solid one (within
        # target_merge_gap_px) are pieces of it cut by something in front (the arm before a red
        # cabinet), not targets. A sparse one (a seam of mixed pixels along a crimson locker's
        # foot, a hoop) has no pieces: the target just below the locker's seam is the target.
        def shaped(blob: _Blob) -> bool:
            return self._target_shaped(blob, width * height)

        others = [b for b in blobs if not shaped(b) and self._target_solid(b)]
        blobs = [b for b in blobs if shaped(b) and all(b.gap(o) > cfg.target_merge_gap_px for o in others)]
        clusters = [c for c in _cluster(blobs, cfg.target_merge_gap_px, shaped)
                    if shaped(c) and not self._fringe(image, c, cfg.target_fringe_hsv, cfg.target_hsv)]
        if not clusters:
            absent[TARGET] = NOT_SEEN
            return None
        # A whole target seen inside the image wins over a piece of something cut by the border.
        inside = [c for c in clusters if not c.touches_border(width, height, cfg.border_margin_px)]
        largest = (inside or clusters)[0]
        rivals = [c for c in (inside or clusters)
                  if c is not largest and c.area >= cfg.ambiguity_area_ratio * largest.area]
        if rivals:
            absent[TARGET] = ambiguous(1 + len(rivals))
            return None
        if not inside:
            absent[TARGET] = CUT_BY_BORDER
            return None
        return largest.u, largest.v

    def _fringe(self, image: np.ndarray, blob: _Blob, neighbour: HsvRange, cue: HsvRange) -> bool:
        """Whether a cue cluster is a colour seam along something of a neighbouring hue: more
        than ``max_fringe_fraction`` of the ring round its bounding box is that colour (and
        not the cue's)."""
        cfg = self.config
        if cfg.max_fringe_fraction >= 1.0 or blob.area > cfg.max_fringe_area_px:
            return False
        height, width = image.shape[:2]
        gap = cfg.fringe_gap_px
        reach = cfg.fringe_ring_px + gap
        x0, y0 = max(0, blob.x0 - reach), max(0, blob.y0 - reach)
        x1, y1 = min(width, blob.x1 + reach + 1), min(height, blob.y1 + reach + 1)
        hsv = cv2.cvtColor(image[y0:y1, x0:x1], cv2.COLOR_BGR2HSV)
        near = cv2.bitwise_and(neighbour.mask(hsv), cv2.bitwise_not(cue.mask(hsv)))
        ring = np.ones(near.shape, dtype=bool)
        ring[max(0, blob.y0 - gap - y0):blob.y1 + gap + 1 - y0,
             max(0, blob.x0 - gap - x0):blob.x1 + gap + 1 - x0] = False
        total = int(ring.sum())
        return total > 0 and int(np.count_nonzero(near[ring])) > cfg.max_fringe_fraction * total

    def _target_shaped(self, blob: _Blob, pixels: int) -> bool:
        """Compact and of bounded size, as a target is (not a big or elongated red thing)."""
        cfg = self.config
        w, h = blob.x1 - blob.x0 + 1, blob.y1 - blob.y0 + 1
        return (blob.area <= cfg.max_target_area_frac * pixels and max(w, h) <= cfg.max_target_aspect * min(w, h)
                and self._target_solid(blob))

    def _target_solid(self, blob: _Blob) -> bool:
        """Filling at least ``min_target_fill`` of its bounding box (not a seam or a hoop)."""
        return blob.area >= self.config.min_target_fill * (blob.x1 - blob.x0 + 1) * (blob.y1 - blob.y0 + 1)

    # -- gripper ------------------------------------------------------------------------------
    def _gripper(self, image: np.ndarray, rects: list[Rect], absent: dict[str, str]
                 ) -> tuple[tuple[float, float] | None, float | None]:
        """G and, when it comes from two pads, the distance between their centroids (px)."""
        cfg = self.config
        height, width = image.shape[:2]
        closing = self._pad_kernel if cfg.pad_closing_px > 1 else None
        blobs = self._blobs(self._regions(image, rects, cfg.gripper_hsv, closing), cfg.min_pad_area_px)
        clusters = [c for c in _cluster(blobs, cfg.pad_merge_gap_px)
                    if cfg.min_pad_px <= c.area <= cfg.max_pad_area_frac * width * height and self._pad_shaped(c)]
        if not clusters:
            absent[GRIPPER] = NOT_SEEN
            return None, None
        # Far smaller than the biggest, a cluster is no pad of the same gripper: a leftover
        # fragment of speckle (or a lone pad's), not counted.
        pads = [c for c in clusters if c.area * cfg.max_pad_area_ratio >= clusters[0].area]
        if len(pads) > 2:
            absent[GRIPPER] = ambiguous(len(pads))
            return None, None
        if any(p.touches_border(width, height, cfg.border_margin_px) for p in pads):
            absent[GRIPPER] = CUT_BY_BORDER
            return None, None
        if len(pads) == 1:
            if not cfg.single_pad_blob:
                absent[GRIPPER] = ONE_PAD
                return None, None
            return (pads[0].u, pads[0].v), None
        big, small = pads
        span = math.hypot(big.u - small.u, big.v - small.v)
        separation = span / math.sqrt(big.area)
        if separation > cfg.max_pad_separation:
            absent[GRIPPER] = ambiguous(2, "too far apart for one gripper")
            return None, None
        if separation < cfg.min_pad_separation:
            absent[GRIPPER] = ambiguous(2, "too close for two pads")
            return None, None
        if cfg.gripper_point == "union":
            big.absorb(small)
            return (big.u, big.v), span
        if cfg.gripper_point == "outline":
            first, second = (_pad_centre(image, pad, cfg.gripper_hsv) for pad in (big, small))
            first, second = _whole_width(first, second), _whole_width(second, first)
            return ((first.u + second.u) / 2.0, (first.v + second.v) / 2.0), span
        return ((big.u + small.u) / 2.0, (big.v + small.v) / 2.0), span

    def _pad_shaped(self, cluster: _Blob) -> bool:
        """Compact, as a finger pad is (not a thin or L-shaped colour seam along an edge)."""
        w, h = cluster.x1 - cluster.x0 + 1, cluster.y1 - cluster.y0 + 1
        return cluster.area >= self.config.min_pad_fill * w * h and max(w, h) <= self.config.max_pad_aspect * min(w, h)

    # -- table edge ---------------------------------------------------------------------------
    def _edge(self, image: np.ndarray, rects: list[Rect],
              absent: dict[str, str]) -> tuple[float | None, float | None, tuple[float, float] | None]:
        bands = self._bands(self._regions(image, rects, self.config.edge_hsv, column_step=self.config.edge_column_step))
        if not bands:
            absent[EDGE_Y] = absent[EDGE_SLOPE] = NOT_SEEN
            return None, None, None
        mx = (image.shape[1] - 1) / 2.0
        # Measured every edge_column_step columns, a band reaches half a step beyond its samples.
        reach = self.config.edge_column_step / 2.0
        crossing = [b for b in bands if b.u[0] - reach <= mx <= b.u[-1] + reach]
        if not crossing:
            # The biggest band's slope (most pixels: usually the nearest edge, seen face on) is
            # still a fair measure for paralleling; its E_Y would be an extrapolation.
            absent[EDGE_Y] = NO_BAND_AT_CENTRE
            return None, max(bands, key=lambda b: b.area).slope, None
        band = max(crossing, key=lambda b: b.at(mx))  # lowest in the image: nearest the robot
        edge_y = self._edge_at_centre(image, band)
        if edge_y is None:
            absent[EDGE_Y] = OCCLUDED_AT_CENTRE
        facing = self._facing_partner(band, bands)
        if facing is not None:
            # At a table corner the band across the middle can be the side edge running away
            # from the robot, the edge it faces ending at the corner short of the middle (seed
            # 106: slopes -0.57 there and +0.26 for the facing edge, whose band ended at column
            # 96; paralleling on the side edge's slope turned the platform 35 deg back and forth).
            # The facing edge gives the slope and the span (its end is the corner); E_Y is its
            # line at M_X when that is a short extrapolation, else the middle band's.
            band = facing
            gap = max(float(facing.u[0]) - mx, mx - float(facing.u[-1]), 0.0)
            if gap <= self.config.max_edge_extrapolation_px:
                edge_y = float(facing.at(mx))
                absent.pop(EDGE_Y, None)
        span = (max(0.0, float(band.u[0]) - reach), min(image.shape[1] - 1.0, float(band.u[-1]) + reach))
        return edge_y, band.slope, span

    def _facing_partner(self, band: _Band, bands: list[_Band]) -> _Band | None:
        """The band meeting ``band`` at a table corner that the robot faces more squarely
        (flatter in the image by ``corner_slope_margin`` at least, and ``min_facing_edge_columns``
        long), or None.

        Seen from outside the table, the edge the robot faces (within 45 deg of square) runs
        across the image flatter than the edge meeting it at the corner, which runs away from
        the robot. The two meet: their ends within two sampled columns and their lines
        within 2 x edge_outlier_px of each other there."""
        cfg = self.config
        step = cfg.edge_column_step
        best = None
        for other in bands:
            if (other is band or abs(other.slope) + cfg.corner_slope_margin > abs(band.slope)
                    or float(other.u[-1] - other.u[0]) < cfg.min_facing_edge_columns):
                continue
            for end_a, end_b in ((float(band.u[0]), float(other.u[-1])), (float(band.u[-1]), float(other.u[0]))):
                joint = (end_a + end_b) / 2.0
                if (abs(end_a - end_b) <= 2 * step and abs(band.at(joint) - other.at(joint)) <= 2 * cfg.edge_outlier_px
                        and (best is None or abs(other.slope) < abs(best.slope))):
                    best = other
        return best

    def _bands(self, regions: list[_Region]) -> list[_Band]:
        """Yellow band pieces with their top boundaries in every edge_column_step-th column,
        split where two edges meet and joined where an occluder cut one band in two."""
        cfg = self.config
        step = cfg.edge_column_step
        min_samples = max(3, -(-cfg.min_edge_columns // step))
        pieces: list[_Band] = []
        for region in regions:
            y0 = region.rect[1]
            for k in range(1, len(region.stats)):
                bx, by, bw, bh, area = (int(s) for s in region.stats[k])
                if bw < min_samples:
                    continue
                # A connected component holds a pixel in every column of its bounding box.
                top = (region.labels[by:by + bh, bx:bx + bw] == k).argmax(axis=0)
                rows = top + (by + y0)
                # A column whose band reaches the image's top row has its boundary above the image.
                cols = np.nonzero(rows >= cfg.border_margin_px)[0]
                if len(cols) < min_samples:
                    continue
                u = ((cols + bx) * step + region.first_column).astype(float)
                # The pixel edge above the first band row (_edge_at_centre does better near M_X).
                pieces.extend(self._split(u, rows[cols] - 0.5, float(area * step), min_samples))
        return [b for b in self._join(pieces) if abs(b.slope) <= cfg.max_edge_slope]

    def _split(self, u: np.ndarray, v: np.ndarray, area: float, min_samples: int, depth: int = 0) -> list[_Band]:
        """Straight bands in a piece's top boundary (samples sorted by column).

        A straight band's samples all lie near one line. Two edges meeting at the table corner
        nearest the robot make a peak: the corner is the lowest point of the boundary and both
        edges rise away from it. Something in front of a band can only hide its top, pushing
        the seen boundary down there: those columns are dropped as occluded. Columns well above
        the fitted line belong to another edge and become their own piece if there are enough.
        """
        cfg = self.config
        line = _least_squares(u, v)
        if line is not None and bool((np.abs(v - (line[0] + line[1] * u)) <= cfg.edge_outlier_px).all()):
            return [_Band(u, v, area, line[0], line[1])]
        if depth < 3:
            k = self._corner(u, v, min_samples)
            if k is not None:
                share = k / len(u)
                return (self._split(u[:k], v[:k], area * share, min_samples, depth + 1)
                        + self._split(u[k:], v[k:], area * (1.0 - share), min_samples, depth + 1))
        a, b, inliers = _robust_line(u, v, cfg.edge_outlier_px)
        if inliers.sum() < min_samples:
            return []
        pieces = [_Band(u[inliers], v[inliers], area * float(inliers.mean()), a, b)]
        above = v < a + b * u - cfg.edge_outlier_px
        if depth < 3 and above.sum() >= min_samples:
            pieces.extend(self._split(u[above], v[above], area * float(above.mean()), min_samples, depth + 1))
        return pieces

    def _corner(self, u: np.ndarray, v: np.ndarray, min_samples: int) -> int | None:
        """Where a boundary made of two straight edges meeting at a table corner splits (the
        index of the first sample of the second edge), or None if it is not such a boundary.

        The best split into two least-squares lines (from running sums, every split at once)
        is a corner if most samples lie near their line, the lines meet at the split and the
        boundary peaks there (the left line descends onto the corner more steeply than the
        right one: a convex corner, nearest the robot; an occluder's kink goes the other way).
        """
        cfg = self.config
        n = len(u)
        if n < 2 * min_samples:
            return None
        zero = np.zeros(1)
        sums = [np.concatenate([zero, np.cumsum(x)]) for x in (np.ones(n), u, v, u * u, u * v, v * v)]

        def sse(lo: np.ndarray | int, hi: np.ndarray | int) -> np.ndarray:
            m, su, sv, suu, suv, svv = (s[hi] - s[lo] for s in sums)
            uu = np.maximum(suu - su * su / m, 1e-9)
            return np.maximum(svv - sv * sv / m - (suv - su * sv / m) ** 2 / uu, 0.0)

        splits = np.arange(min_samples, n - min_samples + 1)
        k = int(splits[np.argmin(sse(0, splits) + sse(splits, n))])
        left, right = _least_squares(u[:k], v[:k]), _least_squares(u[k:], v[k:])
        if left is None or right is None:
            return None
        tolerance = cfg.edge_outlier_px
        near = (np.abs(v[:k] - (left[0] + left[1] * u[:k])) <= tolerance).sum() + \
            (np.abs(v[k:] - (right[0] + right[1] * u[k:])) <= tolerance).sum()
        joint = (u[k - 1] + u[k]) / 2.0
        gap = abs((left[0] + left[1] * joint) - (right[0] + right[1] * joint))
        if near >= 0.9 * n and gap <= 2.0 * tolerance and left[1] - right[1] >= 0.05:
            return k
        return None

    def _join(self, pieces: list[_Band]) -> list[_Band]:
        """Unite pieces of one straight band cut in two by an occluder: each line runs within
        edge_merge_px of the other's samples (median). Joined samples are refitted."""
        cfg = self.config
        bands = list(pieces)
        joined = True
        while joined and len(bands) > 1:
            joined = False
            for i in range(len(bands)):
                for j in range(i + 1, len(bands)):
                    p, q = bands[i], bands[j]
                    if (np.median(np.abs(q.v - p.at(q.u))) > cfg.edge_merge_px
                            or np.median(np.abs(p.v - q.at(p.u))) > cfg.edge_merge_px):
                        continue
                    u, v = np.concatenate([p.u, q.u]), np.concatenate([p.v, q.v])
                    order = np.argsort(u, kind="stable")
                    u, v = u[order], v[order]
                    a, b, inliers = _robust_line(u, v, cfg.edge_outlier_px)
                    bands[i] = _Band(u[inliers], v[inliers], p.area + q.area, a, b)
                    bands.pop(j)
                    joined = True
                    break
                if joined:
                    break
        return bands

    def _edge_at_centre(self, image: np.ndarray, band: _Band) -> float | None:
        """E_Y: the band's top boundary in its sampled columns within edge_window_px of M_X,
        refined to sub-pixel and fitted with a line evaluated at M_X. None unless the band is
        measured right at M_X (a sample within one column step of it) and in at least
        2 x min_edge_side_columns columns of the window: else something hides it there."""
        cfg = self.config
        mx = (image.shape[1] - 1) / 2.0
        offset = np.abs(band.u - mx)
        near = offset <= cfg.edge_window_px
        if near.sum() < 2 * cfg.min_edge_side_columns or offset.min() > cfg.edge_column_step:
            return None
        u = band.u[near]
        rows = (band.v[near] + 0.5).astype(np.intp)  # the first band row in each column
        line = _least_squares(u, self._refine_boundary(image, u.astype(np.intp), rows))
        return None if line is None else line[0] + line[1] * mx

    @staticmethod
    def _refine_boundary(image: np.ndarray, columns: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Sub-pixel row of a band's top boundary in each column, given its first band row r.

        The pixels around the boundary mix the colour above it and the band's colour in
        proportion to how much of each pixel the band covers (the camera's interpolating
        distortion remap, or a steep edge crossing a pixel diagonally, spreads that over more
        than one row). Measured along the difference between the colour three rows above r and
        the band's colour two rows below it, the band's share of the four pixels between is
        the length of band they hold: the boundary lies that far above their bottom. Columns
        where the two colours cannot be told apart keep the pixel edge above row r.
        """
        refined = rows.astype(float) - 0.5
        usable = (rows >= 3) & (rows + 2 < image.shape[0])
        if not usable.any():
            return refined
        r, c = rows[usable], columns[usable]
        # Rows r-3 (above), r-2 .. r+1 (transitional) and r+2 (band) of each column, at once.
        pixels = image[r[None, :] + np.arange(-3, 3)[:, None], c[None, :]].astype(np.float32)
        above, band = pixels[0], pixels[5]
        contrast = band - above
        power = (contrast * contrast).sum(axis=1)
        # Each pixel's share, clipped to 0..1: a band pixel brighter than the reference (the
        # band's lit top face above its front face) is all band, not more.
        shares = ((pixels[1:5] - above) * contrast).sum(axis=2) / np.maximum(power, 1.0)
        share = np.clip(shares, 0.0, 1.0).sum(axis=0)
        good = power > 30.0 ** 2  # a colour difference well above the pixel noise
        refined[np.nonzero(usable)[0][good]] = (r + 1.5 - share)[good]
        return refined

__all__ = [
    "CUES",
    "CUT_BY_BORDER",
    "EDGE_SLOPE",
    "EDGE_Y",
    "FEATURE_NAMES",
    "GRIPPER",
    "NOT_SEEN",
    "NO_BAND_AT_CENTRE",
    "OCCLUDED_AT_CENTRE",
    "ONE_PAD",
    "TARGET",
    "HsvRange",
    "ImageFeatures",
    "StereoFeatures",
    "Vision",
    "VisionConfig",
    "ambiguous",
]
