"""bench.adaptation's summary from a hand-made record (no rig): the paper's clean-sequence
condition beside the looser one, and the re-learning's own robot time from the docks'
per-operation clock."""

from __future__ import annotations

import json

from bench.adaptation import summarize
from bench.results import document, validate


def _sequence(k: int, adjust: int, rotations: int, sweeps: int, explore_s: float = 0.0) -> dict:
    by_operation = {"center": 2.0, "approach": 10.0, "reach": 3.0}
    if sweeps:
        by_operation["explore"] = explore_s
    return {"sequence": k, "ok": True, "held": True, "reason": "grasped and raised", "first_reach_error_px": 3.0,
            "adjust_steps": adjust, "reach_attempts": 1, "corrective_rotations": rotations, "sweeps": sweeps,
            "wall_s": 5.0, "robot_s": 15.0 + explore_s, "robot_s_by_operation": by_operation, "collisions": []}


def _raw() -> dict:
    return {"time_scale": 1.0, "training_wall_s": 0.1, "networks_loaded": True,
            "scenes": [{"seed": 3, "sequences": [_sequence(1, 2, 3, 1, 60.0), _sequence(2, 0, 2, 0),
                                                 _sequence(3, 0, 0, 0)]},
                       {"seed": 6, "sequences": [_sequence(1, 1, 1, 1, 80.0), _sequence(2, 0, 1, 0),
                                                 _sequence(3, 0, 1, 0)]}],
            "adapted_after": {"3": 1, "6": 1}, "clean_after": {"3": 2, "6": None}}


def test_summary_gives_the_papers_clean_sequence_and_the_relearning_robot_time(tmp_path):
    exp = summarize(_raw(), tmp_path)
    validate(json.loads(json.dumps(document([exp], True, "t", 2))))
    by_name = {f.name: f for f in exp.figures}
    looser = by_name["sequences before one with no adjusting step and one reach"]
    assert looser.value == 1.0 and looser.n == 2
    clean = by_name["sequences before the paper's clean one (no adjusting step, one reach, no corrective rotation)"]
    assert clean.headline and clean.value == 2.0 and clean.n == 1 and "1 of 2" in clean.note
    relearning = by_name["re-learning (the sweep, its fitting and the drive back and forth), robot time per dock "
                         "that ran it"]
    assert relearning.value == 70.0 and relearning.n == 2
    assert any("time scale 1" in n for n in exp.notes)


def test_the_notes_say_which_relearnings_carried_the_set_over_through_the_view_change(tmp_path):
    raw = _raw()
    first, second = (scene["sequences"][0] for scene in raw["scenes"])
    first["relearning"] = [{"samples": 22, "retired": 63, "carried_over": 41, "view_change_fit_px": 0.62,
                            "set_size": 63}]
    second["relearning"] = [{"samples": 60, "retired": 63, "carried_over": 0, "view_change_fit_px": 2.31,
                             "set_size": 63}]
    exp = summarize(raw, tmp_path)
    assert any("Of 2 re-learnings, 1 carried the set over" in n and "0.62, 2.31 px" in n for n in exp.notes), exp.notes
