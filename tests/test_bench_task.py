"""bench.task's summary from hand-made docks (no rig): the schema holds and the plots are written."""

from __future__ import annotations

import json

from bench.results import document, validate
from bench.task import summarize
from simrig.scene import Scene


def _dock(seed: int, navigated: bool, ok: bool = True, robot_s: float = 60.0, distance_mm: float = 600.0) -> dict:
    path = [{"t": float(i), "x": 10.0 * i, "y": (5.0 * i if navigated else 0.0), "heading": 0.0,
             "odo_x": 10.0 * i, "odo_y": 0.0} for i in range(20)]
    return {"seed": seed, "expected_navigation": navigated, "navigated": navigated, "ok": ok, "held": ok,
            "reason": "grasped and raised" if ok else "reach failed: target out of reach",
            "robot_s": robot_s, "wall_s": robot_s / 10, "distance_mm": distance_mm, "operations": 12,
            "by_operation": {"center": 3, "approach": 5, "reach": 1, "grasp": 1, "raise": 1, "adjust": 1},
            "reach_attempts": 1, "adjust_steps": 2, "corrective_rotations": 3, "first_reach_error_px": 3.2,
            "final_error_px": 1.1, "path": path,
            "collisions": [] if ok else [{"time_s": 3.0, "link": "finger_left", "other": "table", "depth_mm": 0.4}],
            "scene": Scene.from_seed(seed).to_dict(),
            "start": {"pose": {"x_mm": 0.0, "y_mm": 0.0, "heading_deg": 0.0},
                      "odometry": {"x_mm": 500.0, "y_mm": 20.0, "heading_deg": 90.0}}}


def _raw() -> dict:
    return {"bench": "task", "quick": True, "seeds": [3, 4, 8], "near_seeds": [3, 4, 6, 7, 10, 12],
            "navigation_seeds": [8, 9, 13, 14], "time_scale": 10.0, "store": "/tmp/store", "wall_s": 90.0,
            "docks": [_dock(3, False), _dock(4, False, ok=False, robot_s=45.0),
                      _dock(8, True, robot_s=300.0, distance_mm=5200.0)], "unit": {}}


def test_summary_validates_and_plots(tmp_path):
    exp = summarize(_raw(), tmp_path)
    validate(json.loads(json.dumps(document([exp], True, "t", 2))))
    assert exp.plots == ["task-path.png", "task-times.png"]
    assert all((tmp_path / p).is_file() for p in exp.plots)
    by_name = {f.name: f for f in exp.figures}
    assert abs(by_name["grasped and held (rig truth), all scenes"].value - 2 / 3) < 1e-9
    nav = by_name["robot time, with navigation, at time scale 10"]
    assert nav.headline and nav.paper == 7.0 and nav.value == 5.0 and nav.seeds == [8]
    assert by_name["distance driven, with navigation"].value == 5.2
    assert by_name["distance driven, with navigation"].paper == 4.5
    assert by_name["robot time, without navigation, at time scale 10"].value == 52.5
    assert any("seed 4" in n for n in exp.notes)
    table_hits = by_name["arm collisions with the table or the platform per dock (rig truth)"]
    assert table_hits.headline and table_hits.value == 1 / 3 and table_hits.note == "1 in all 3 docks"


def test_no_navigating_dock_still_validates(tmp_path):
    raw = _raw()
    raw["docks"] = raw["docks"][:2]
    exp = summarize(raw, tmp_path)
    validate(document([exp], True, "t", 2))
    assert exp.plots == ["task-times.png"]
    assert by_value_none(exp, "robot time, with navigation, at time scale 10")


def by_value_none(exp, name: str) -> bool:
    figure = next(f for f in exp.figures if f.name == name)
    return figure.value is None and bool(figure.note)


def test_odometry_is_put_on_the_true_start():
    from bench.task import _odometry_from_start

    start = {"pose": {"x_mm": 100.0, "y_mm": 0.0, "heading_deg": 0.0},
             "odometry": {"x_mm": 500.0, "y_mm": 20.0, "heading_deg": 90.0}}
    path = [{"x": 100.0, "y": 0.0, "odo_x": 500.0, "odo_y": 20.0},
            {"x": 200.0, "y": 0.0, "odo_x": 500.0, "odo_y": 120.0}]
    moved = _odometry_from_start(path, start)
    assert abs(moved[0]["odo_x"] - 100.0) < 1e-9 and abs(moved[0]["odo_y"]) < 1e-9
    assert abs(moved[1]["odo_x"] - 200.0) < 1e-9 and abs(moved[1]["odo_y"]) < 1e-9


def test_the_full_run_docks_fifty_unseen_scenes_twenty_of_them_navigating():
    from bench.task import NAVIGATION_SEEDS, NEAR_SIDE_SEEDS, needs_navigation, unseen_seeds

    seeds = unseen_seeds()
    assert len(seeds) == len(set(seeds)) == 50
    assert sum(needs_navigation(s) for s in seeds) == 20
    # Neither the training scene (seed 1) nor a test's scene is among them.
    assert not set(seeds) & ({1} | set(NEAR_SIDE_SEEDS) | set(NAVIGATION_SEEDS))
    # The depth rule agrees with the scenes the tests know as navigating or not.
    assert [needs_navigation(s) for s in NEAR_SIDE_SEEDS + NAVIGATION_SEEDS] == [False] * 6 + [True] * 4


def test_the_robot_time_of_each_operation_is_reported_per_dock(tmp_path):
    raw = _raw()
    raw["docks"][0]["robot_s_by_operation"] = {"center": 10.0, "approach": 30.0, "reach": 15.0,
                                               "after the last operation": 5.0}
    raw["docks"][1]["robot_s_by_operation"] = {"center": 6.0, "approach": 24.0, "adjust": 12.0}
    exp = summarize(raw, tmp_path)
    validate(json.loads(json.dumps(document([exp], True, "t", 2))))
    by_name = {f.name: f for f in exp.figures}
    approach = by_name["robot time in approach, without navigation, per dock"]
    assert (approach.value, approach.n, approach.seeds) == (27.0, 2, [3, 4])
    assert by_name["robot time in adjust, without navigation, per dock"].value == 6.0  # none in seed 3's dock
    assert "robot time in approach, with navigation, per dock" not in by_name  # seed 8 was not timed
