"""bench.noise_floor: the millimetres it reports are the looks triangulated through the two
camera models, its spread and bias the looks' (the rig's camera models, no rig needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench import noise_floor, stereo
from simrig.scene import Scene

CAMS = stereo.cameras(Scene())
POINT = np.array([500.0, 0.0, 650.0])  # the docked target's neighbourhood, in the platform's frame


def _images_of(point_mm: np.ndarray) -> list[float]:
    return [float(v) for side in ("left", "right") for v in CAMS[side].project(point_mm, stereo.POSE)]


def test_spread_is_the_looks_scatter_and_bias_their_mean_against_the_truth():
    truth = _images_of(POINT)
    rng = np.random.default_rng(0)
    offset = np.array([0.0, 0.0, -3.0])  # vision reads the point 3 mm low
    looks = [_images_of(POINT + offset + rng.normal(0.0, 0.2, size=3)) for _ in range(400)]
    measured = noise_floor._spread_and_bias(looks, truth, CAMS)
    assert measured["looks"] == 400
    assert measured["bias_mm"] == pytest.approx(3.0, abs=0.05)
    assert measured["spread_mm"] == pytest.approx(0.2 * math.sqrt(3), rel=0.1)
    # In px, the 3 mm drop as the left camera images it at that point (1.64 px lower: v grows downwards).
    shift = np.subtract(_images_of(POINT + offset), truth)
    assert measured["bias_px"]["left"][1] == pytest.approx(shift[1], abs=0.02)
    assert measured["bias_px"]["right"][1] == pytest.approx(shift[3], abs=0.02)


def test_still_looks_have_no_spread():
    truth = _images_of(POINT)
    measured = noise_floor._spread_and_bias([truth, truth, truth], truth, CAMS)
    assert measured["spread_mm"] == 0.0 and measured["bias_mm"] == 0.0


def test_the_summary_counts_only_the_placements_that_measured_each_figure():
    raw = {"looks": 30, "placements": {
        "centre": {"gripper": {"spread_mm": 0.2, "bias_mm": 3.0}, "target": {"spread_mm": 0.1, "bias_mm": 1.0},
                   "error_px": {"mean": 15.0, "std": 0.05}},
        "left": {"target": {"spread_mm": 0.3, "bias_mm": 0.5}}}}
    summary = noise_floor.summary_of(raw)
    assert summary["gripper_bias_mm"] == {"mean": 3.0, "n": 1}
    assert summary["target_spread_mm"] == {"mean": 0.2, "n": 2}
    assert summary["error_std_px"] == {"mean": 0.05, "n": 1} and summary["placements"] == 2


def test_the_report_view_gives_each_figure_over_the_placements_that_measured_it(tmp_path):
    raw = {"looks": 30, "hover_mm": 30.0, "placements": {
        "centre": {"gripper": {"spread_mm": 0.2, "bias_mm": 3.0}, "target": {"spread_mm": 0.1, "bias_mm": 1.0},
                   "error_px": {"mean": 15.0, "std": 0.05}},
        "left": {"target": {"spread_mm": 0.3, "bias_mm": 0.5}}}}
    exp = noise_floor.summarize(raw, tmp_path)
    by_name = {f.name: f for f in exp.figures}
    bias = by_name["G, the grasp point: vision's mean against the true point, by stereo"]
    assert (bias.value, bias.n, bias.unit, bias.headline) == (3.0, 1, "mm", True)
    assert by_name["T, the target's centre: spread between looks, by stereo"].value == pytest.approx(0.2)
    assert "1 of 2 placements" in bias.over and "at 1 of 2" in exp.notes[0]
