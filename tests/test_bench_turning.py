"""bench.turning: the summary of a hand-made raw dict (shaped like the bench's output)
validates and plots; no rig."""

from __future__ import annotations

from pathlib import Path

from bench import turning
from bench.results import document, validate


def _trial(operation: str, method: str, distance: str, offset: float, left: float) -> dict:
    vision = "vision_px" if operation == "centering" else "vision_slope"
    image = "true_px" if operation == "centering" else "true_slope"
    unit = 5.0 if operation == "centering" else 0.009  # per degree
    start = -offset
    trial = {"operation": operation, "method": method, "distance": distance, "x_mm": 900.0, "offset_deg": offset,
             "start_heading_deg": offset, "ok": True, "reason": "", "rotation_deg": offset * (1 - left),
             "true_rotation_deg": offset * (1 - left),
             "before": {vision: start * unit, "true_deg": start, image: start * unit},
             "after": {vision: start * left * unit, "true_deg": start * left, image: start * left * unit}}
    if operation == "paralleling":
        trial["turns"] = 1
    return trial


def _raw() -> dict:
    trials = []
    for distance, left in (("near", 0.2), ("far", 0.1)):
        for offset in (-8.0, 4.0):
            for operation in turning.OPERATIONS:
                for k, method in enumerate(turning.METHODS):
                    trials.append(_trial(operation, method, distance, offset, left + 0.02 * k))
    # One turn that could not be measured afterwards.
    trials.append({"operation": "centering", "method": "linear", "distance": "far", "x_mm": 250.0, "offset_deg": 8.0,
                   "start_heading_deg": 8.0, "ok": True, "reason": "target not seen in both images after the turn",
                   "rotation_deg": -7.0, "true_rotation_deg": -7.1,
                   "before": {"vision_px": 40.0, "true_deg": -8.0, "true_px": 40.0}})
    return {"bench": "turning", "schema": 1, "quick": True, "seeds": [0], "training_scene_seed": 1,
            "distances_mm": {"near": 900.0, "far": 250.0}, "offsets_deg": [-8.0, 4.0],
            "geometry": {"near": {"target_mm": 580.0, "near_edge_mm": 450.0},
                         "far": {"target_mm": 1230.0, "near_edge_mm": 1100.0}},
            "training_geometry": {"x_mm": 247.0, "y_mm": 38.0, "closest_legal_mm": 650.0, "target_mm": 960.0,
                                  "near_edge_mm": 822.0},
            "methods": list(turning.METHODS), "paper": turning.PAPER_5_2,
            "fit": {"linear": {"centering": {"samples_offered": 24, "samples_kept": 24, "input_span": 256.0,
                                             "ratio_per_deg": [-12.7]},
                               "paralleling": {"samples_offered": 14, "samples_kept": 14, "input_span": 0.6,
                                               "ratio_per_deg": [-0.0113]}}},
            "trials": trials, "summary": turning.summarise(trials, ["near", "far"])}


def test_summary_of_a_hand_made_raw_validates_and_plots(tmp_path: Path):
    exp = turning.summarize(_raw(), tmp_path)
    validate(document([exp], True, "t", 2))
    assert exp.plots and all((tmp_path / name).is_file() for name in exp.plots)
    headline = [f for f in exp.figures if f.headline]
    # One row per operation, the three methods side by side.
    assert {f.method for f in headline} == set(turning.METHODS)
    assert len({f.name for f in headline}) == 2
    near = next(f for f in exp.figures if f.method == "novice"
                and f.name == "centering, near: residual bearing error after one turn (truth)")
    assert abs(near.value - 0.2 * 6.0) < 1e-9 and near.n == 2  # |-8| and |4| scaled by what is left
    unmeasured = next(f for f in exp.figures if f.method == "linear"
                      and f.name == "centering, far: residual bearing error after one turn (truth)")
    assert unmeasured.n == 2 and "not made or not measurable" in unmeasured.note


def test_summarise_counts_and_takes_absolute_residuals():
    raw = _raw()
    cell = raw["summary"]["paralleling"]["near"]["novice"]
    assert cell["turned"] == cell["attempts"] == 2
    assert cell["residual_true_deg"]["mean"] > 0 and abs(cell["remaining_fraction"]["mean"] - 0.2) < 1e-9
    failed = raw["summary"]["centering"]["far"]["linear"]
    assert failed["attempts"] == 3 and failed["turned"] == 2 and sum(failed["failed"].values()) == 1
