"""bench.stereo: the summary of a hand-made raw dict validates and plots; the computation
itself (camera model only, no rig) is cheap enough to check too."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench import stereo
from bench.results import document, validate


def _result(case: str, error: float) -> dict:
    return {"case": case, "estimate_paper_frame_mm": {"x": 0.0, "z": 1019.3 + error, "height": 605.0},
            "error_mm": error, "error_floor_mm": error * 0.95, "error_x_mm": 0.0, "error_z_mm": error,
            "error_height_mm": -0.3 * error}


def _raw() -> dict:
    cases = [{"name": "left +0, right +0 (u)", "paper_pixels": [0, 0], "du": {"left": 0, "right": 0},
              "dv": {"left": 0, "right": 0}},
             {"name": "left +1, right +0 (u)", "paper_pixels": [1, 0], "du": {"left": -1, "right": 0},
              "dv": {"left": 0, "right": 0}},
             {"name": "left +1, right +1 (u)", "paper_pixels": [1, 1], "du": {"left": -1, "right": 1},
              "dv": {"left": 0, "right": 0}},
             {"name": "left +1 px v", "paper_pixels": None, "du": {"left": 0, "right": 0},
              "dv": {"left": 1, "right": 0}}]
    errors = {"left +0, right +0 (u)": 0.0, "left +1, right +0 (u)": 4.5, "left +1, right +1 (u)": 8.7,
              "left +1 px v": 1.2}

    def point(z: float, scale: float) -> dict:
        return {"position_mm": [z - 200.0, 0.0, 605.0], "paper_frame_mm": {"x": 0.0, "z": z, "height": 605.0},
                "image_px": {"left": [127.5, 119.5], "right": [127.5, 119.5]},
                "results": [_result(name, e * scale) for name, e in errors.items()]}

    return {
        "bench": "stereo", "schema": 1, "quick": True,
        "cameras": {"deg_per_px_at_centre": 0.1199, "floor_deg_per_px_at_centre": 0.1261},
        "cases": cases,
        "points": {"axes meet (paper's point)": point(1019.3, 1.0),
                   "docked target (standard scene)": point(730.0, 0.6)},
        "sweep": [{"depth_mm": d, **point(d, d / 1019.3)} for d in (600.0, 1000.0, 1400.0)],
        "paper_table": list(stereo.PAPER_TABLE),
        "planar": {"paper_deg_per_px": 0.1176,
                   "paper_formula_paper_deg": stereo.planar(73.6, 600.0, 0.1176),
                   "paper_formula_rig_deg": stereo.planar(73.6, 600.0, 0.1261)},
    }


def test_summary_of_a_hand_made_raw_validates_and_plots(tmp_path: Path):
    exp = stereo.summarize(_raw(), tmp_path)
    validate(document([exp], True, "t", 2))
    assert exp.plots and all((tmp_path / name).is_file() for name in exp.plots)
    headline = [f for f in exp.figures if f.headline]
    assert headline and all(f.unit == "mm" for f in headline)
    paper_4 = [f for f in exp.figures if f.name == "left +1, right +0 (u) at the paper's point: 3-D error"]
    assert {f.method for f in paper_4} == {"novice", "paper eqs. 3, 6, 7 recomputed"}
    assert all(f.paper == 4.0 for f in paper_4)


def test_paper_equations_give_the_papers_table():
    for row, ours in zip(stereo.PAPER_TABLE, stereo.planar(73.6, 600.0, 0.1176)):
        # The paper prints |x|, and rounds or truncates (2.27 -> 2.3, 7.78 -> 7.7).
        assert abs(abs(ours["x_mm"]) - row["x_mm"]) < 0.1 and abs(ours["z_mm"] - row["z_mm"]) < 0.1
        assert abs(ours["error_mm"] - row["error_mm"]) < 0.1


def test_camera_model_triangulation_round_trips_and_signs_follow_the_paper():
    out = stereo.run()
    meet = out["points"]["axes meet (paper's point)"]
    assert abs(meet["paper_frame_mm"]["z"] - 1019.3) < 0.5 and abs(meet["paper_frame_mm"]["x"]) < 1e-6
    results = {r["case"]: r for r in meet["results"]}
    assert results["left +0, right +0 (u)"]["error_mm"] < 1e-6
    # A positive error turns the rays outward: the point moves away (both) or nearer (both negative).
    assert results["left +1, right +1 (u)"]["error_z_mm"] > 0 > results["left -1, right -1 (u)"]["error_z_mm"]
    for name in ("left +1, right +0 (u)", "left +1, right +1 (u)"):
        assert 3.0 < results[name]["error_mm"] < 12.0
    # The sweep grows with depth.
    errors = [next(r["error_mm"] for r in s["results"] if r["case"] == "left +1, right +0 (u)") for s in out["sweep"]]
    assert len(errors) > 5 and np.all(np.diff(errors) > 0)
    assert math.isclose(out["cameras"]["focal_px"], 128 / math.tan(math.radians(15.0)), rel_tol=1e-9)
