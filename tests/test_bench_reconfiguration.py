"""bench.reconfiguration's summary from a hand-made record (no rig): grasped by the third
sequence, the first grasp's sequence, and training from the start pose, per condition."""

from __future__ import annotations

import json

from bench.reconfiguration import CONDITIONS, summarize
from bench.results import document, validate


def _dock(ok: bool, sweeps: int = 0) -> dict:
    return {"ok": ok, "held": ok, "reason": "grasped and raised" if ok else "reach failed: target out of reach",
            "reach_attempts": 1, "adjust_steps": 0, "corrective_rotations": 1, "navigated": False, "sweeps": sweeps,
            "robot_s": 40.0, "robot_s_by_operation": {}, "collisions": []}


def _row(name: str, scene: int, docks: list[dict], trained: bool, after: bool) -> dict:
    return {"name": name, "what": CONDITIONS[name][0], "scene": scene, "docks": docks,
            "train": {"ok": trained, "reason": "" if trained else "reaching: only 0 of 63 postures", "reports": [],
                      "robot_s": 600.0},
            "dock_after_train": _dock(after)}


def test_summary_counts_grasps_by_the_third_sequence_and_after_training(tmp_path):
    raw = {"bench": "reconfiguration", "quick": False, "scenes": [3, 10], "sequences": 3, "time_scale": 10.0,
           "conditions": [_row("forearm longer", 3, [_dock(False, 1), _dock(True), _dock(True)], True, True),
                          _row("forearm longer", 10, [_dock(False), _dock(False), _dock(False)], False, False),
                          _row("camera moved", 3, [_dock(True), _dock(True), _dock(True)], True, True)]}
    exp = summarize(raw, tmp_path)
    validate(json.loads(json.dumps(document([exp], True, "t", 2))))
    by_name = {f.name: f for f in exp.figures}
    assert by_name["forearm longer: grasped by the third sequence"].value == 0.5
    first = by_name["forearm longer: sequence of the first grasp"]
    assert first.value == 2.0 and first.n == 1 and "1 scene(s) with no grasp" in first.note
    assert by_name["forearm longer: train from the start pose, then one dock, grasped"].value == 0.5
    assert by_name["camera moved: grasped by the third sequence"].value == 1.0
    assert by_name["camera moved: sequence of the first grasp"].value == 1.0
    assert by_name["forearm longer: training from the start pose, robot time"].value == 10.0
    notes = " ".join(exp.notes)
    assert "forearm longer, scene 10, training: reaching: only 0 of 63 postures" in notes
    assert "forearm longer, scene 10, dock after training" in notes
