"""bench.training's summary from a hand-made cost record (no rig): the schema holds and the plot is written."""

from __future__ import annotations

import json

from bench.results import document, validate
from bench.training import summarize


def _raw(trained_now: bool = True) -> dict:
    return {
        "bench": "training", "store": "/tmp/store", "trained_now": trained_now, "wall_s": 130.0,
        "cost": {"wall_s": 128.0, "robot_s": 1290.0, "time_scale": 10.0, "scene_seed": 1,
                 "collecting": {"approaching": {"wall_s": 30.0, "robot_s": 300.0},
                                "turning": {"wall_s": 20.0, "robot_s": 200.0},
                                "reaching": {"wall_s": 50.0, "robot_s": 500.0},
                                "adjusting": {"wall_s": 18.0, "robot_s": 180.0}},
                 "reports": [{"procedure": "reaching", "samples": 63, "wanted": 63}],
                 "fitting_wall_s": 9.0, "plan": {"reaching": 63}},
        "networks": {"approaching": {"samples": 40, "steps_trained": 20000},
                     "centering": {"samples": 24, "steps_trained": 20000},
                     "paralleling": {"samples": 24, "steps_trained": 20000},
                     "reaching": {"samples": 63, "steps_trained": 60000},
                     "adjusting": {"samples": 40, "steps_trained": 40000},
                     "centering_gaussian": {"samples": 24, "steps_trained": 20000}},
        "unit": {},
    }


def test_summary_validates_and_plots(tmp_path):
    exp = summarize(_raw(), tmp_path)
    validate(json.loads(json.dumps(document([exp], True, "t", 2))))
    assert exp.plots and all((tmp_path / p).is_file() for p in exp.plots)
    by_name = {f.name: f for f in exp.figures}
    total = by_name["collect and train all five networks, robot time at time scale 10"]
    assert total.headline and total.paper == 20.0 and abs(total.value - 21.5) < 1e-9
    assert by_name["reaching training samples"].value == 63
    assert by_name["training samples, all five networks"].value == 40 + 24 + 24 + 63 + 40
    assert by_name["collecting for turning, wall time"].value == 20.0
    assert any("approximately twenty minutes" in n for n in exp.notes)


def test_reused_record_says_so(tmp_path):
    exp = summarize(_raw(trained_now=False), tmp_path)
    validate(document([exp], False, "t", 2))
    assert any("already held networks" in n for n in exp.notes)


def test_motions_without_a_sample_are_counted_by_reason_and_as_a_share(tmp_path):
    raw = _raw()
    raw["cost"]["reports"] = [
        {"procedure": "reaching", "samples": 63, "wanted": 63, "motions": 113,
         "rejected": {"gripper not seen in both images": 50},
         "skipped": {"predicted unseen from this sweep's looks so far": 79}},
        {"procedure": "adjusting", "samples": 40, "wanted": 40, "motions": 87, "rejected": {}, "skipped": {}}]
    exp = summarize(raw, tmp_path)
    validate(json.loads(json.dumps(document([exp], True, "t", 2))))
    by_name = {f.name: f for f in exp.figures}
    share = by_name["motions that gave no sample, share of all motions"]
    assert share.headline and share.better == "lower" and abs(share.value - 25.0) < 1e-9  # 50 of 200
    assert by_name["reaching: motions without a sample: gripper not seen in both images"].value == 50
    assert by_name["reaching: candidates not moved to: predicted unseen from this sweep's looks so far"].value == 79
