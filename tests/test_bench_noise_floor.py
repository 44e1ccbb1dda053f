"""bench.noise_floor: the millimetres it reports come from the image deviations through both
cameras' Jacobians, and its spread and bias are the looks' (no rig needed to check that)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench import noise_floor

# Two toed-in cameras at about 1 m: ~0.33 px per mm across, depth seen as opposite u shifts.
JACOBIANS = {"left": np.array([[0.33, 0.05, 0.0], [0.0, 0.02, -0.33]]),
             "right": np.array([[0.33, -0.05, 0.0], [0.0, -0.02, -0.33]])}


def _images_of(displacement_mm: np.ndarray) -> np.ndarray:
    return np.concatenate([JACOBIANS[side] @ displacement_mm for side in ("left", "right")])


def test_a_stereo_deviation_maps_back_to_the_displacement_that_made_it():
    moves = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, -3.0], [0.5, -1.0, 0.25]])
    deviations = np.stack([_images_of(m) for m in moves])
    assert noise_floor.stereo_mm(deviations, JACOBIANS) == pytest.approx(moves, abs=1e-9)


def test_spread_is_the_looks_scatter_and_bias_their_mean_against_the_truth():
    truth = [100.0, 120.0, 140.0, 120.0]
    rng = np.random.default_rng(0)
    offset = np.array([0.0, 0.0, 3.0])  # vision reads the point 3 mm low
    scatter = rng.normal(0.0, 0.2, size=(400, 3))
    looks = [list(np.asarray(truth) + _images_of(offset + s)) for s in scatter]
    measured = noise_floor._spread_and_bias(looks, truth, JACOBIANS)
    assert measured["looks"] == 400
    assert measured["bias_mm"] == pytest.approx(3.0, abs=0.05)
    assert measured["spread_mm"] == pytest.approx(0.2 * math.sqrt(3), rel=0.1)
    assert measured["bias_px"]["left"][1] == pytest.approx(-0.99, abs=0.02)  # -0.33 px per mm, 3 mm


def test_still_looks_have_no_spread():
    truth = [10.0, 20.0, 30.0, 20.0]
    measured = noise_floor._spread_and_bias([truth, truth, truth], truth, JACOBIANS)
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
