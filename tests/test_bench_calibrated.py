"""bench.calibrated's summary on a small hand-made raw dict: schema-valid, with its plot."""

from __future__ import annotations

from bench.calibrated import CONDITIONS, PEER, summarize
from bench.results import document, validate


def _trial(condition, method, region, mm, px):
    return {"condition": condition, "method": method, "region": region, "motions": 1, "ok": mm is not None,
            "reason": "" if mm is not None else "target out of reach", "px_true": px, "px_vision": None, "mm": mm,
            "wall_s": 2.0, "robot_s": 20.0}


def test_summarize_validates_and_plots(tmp_path):
    trials = []
    for k, condition in enumerate(CONDITIONS):
        for region in ("centre", "left"):
            trials.append(_trial(condition, "novice", region, 12.0 + 40 * k, 5.0 + k))
            trials.append(_trial(condition, PEER, region, 3.0 + 40 * k if region == "centre" else None, 0.7 + k))
    raw = {"bench": "calibrated", "quick": True, "seeds": [0], "conditions": list(CONDITIONS),
           "regions": ["centre", "left"], "trials": trials,
           "calibration": {"images": 20, "poses": 10, "robot_s": 52.0, "wall_s": 5.0,
                           "left": {"pose_rms_px": 0.5}, "right": {"pose_rms_px": 0.6},
                           "error_vs_exact": {"left": {"position_mm": 28.0}, "right": {"position_mm": 50.0}}},
           "novice_training_cost": {"wall_s": 300.0, "robot_s": 3000.0, "time_scale": 10.0}}
    exp = summarize(raw, tmp_path)
    validate(document([exp], True, "t", 2))
    assert (tmp_path / exp.plots[0]).is_file()
    methods = {f.method for f in exp.figures}
    assert methods == {"novice", PEER}
    assert any(f.headline and f.method == PEER and f.unit == "mm" for f in exp.figures)
    peer_unperturbed = next(f for f in exp.figures if f.method == PEER and f.name == "final reach error, unperturbed")
    assert peer_unperturbed.value == 3.0 and "1 of 2" in peer_unperturbed.note
