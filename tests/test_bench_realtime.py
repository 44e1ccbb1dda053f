"""bench.realtime's summary from a hand-made record (no rig): the time-scale-1 rows, a median
over the docks that did not navigate, and failures named."""

from __future__ import annotations

import json

from bench.realtime import summarize
from bench.results import document, validate


def _dock(seed: int, robot_s: float, ok: bool = True, held: bool = True, navigated: bool = False) -> dict:
    return {"seed": seed, "navigated": navigated, "ok": ok, "held": held, "reason": "grasped and raised",
            "robot_s": robot_s, "robot_s_by_operation": {"approach": robot_s / 2, "reach": 3.0}}


def _raw() -> dict:
    return {
        "bench": "realtime", "time_scale": 1.0, "quick": True, "wall_s": 400.0,
        "training": {"cost": {"robot_s": 220.0, "wall_s": 221.0, "time_scale": 1.0, "scene_seed": 1,
                              "collecting": {"approaching": {"robot_s": 79.0, "wall_s": 79.0},
                                             "reaching": {"robot_s": 86.0, "wall_s": 86.0}},
                              "reports": [{"procedure": "reaching", "motions": 100,
                                           "rejected": {"gripper not seen in both images": 20}},
                                          {"procedure": "approaching", "motions": 60, "rejected": {}}]},
                     "networks": {}},
        "task": {"docks": [_dock(3, 16.0), _dock(4, 14.0), _dock(6, 30.0, held=False),
                           _dock(8, 150.0, navigated=True)]},
    }


def test_summary_gives_training_and_near_side_docks_at_time_scale_1(tmp_path):
    exp = summarize(_raw(), tmp_path)
    validate(json.loads(json.dumps(document([exp], True, "t", 2))))
    by_name = {f.name: f for f in exp.figures}
    training = by_name["train all five networks from nothing, robot time at time scale 1"]
    assert training.headline and training.paper == 20.0 and abs(training.value - 220.0 / 60.0) < 1e-9
    assert by_name["training motions that gave no sample, share of all motions"].value == 100.0 * 20 / 160
    median = by_name["dock and grasp without navigation, robot time at time scale 1, median"]
    # The navigated dock (150 s) is no dock without navigation; the unheld one still took its time.
    assert median.headline and median.value == 16.0 and median.paper == 60.0
    assert by_name["robot time in approach, per dock without navigation, at time scale 1"].value == (8 + 7 + 15) / 3
    assert by_name["grasped and held (rig truth), near-side scenes"].value == 0.75
    assert any("seed 6" in n and "not held by rig truth" in n for n in exp.notes)
    assert any("seeds [8]" in n for n in exp.notes)
