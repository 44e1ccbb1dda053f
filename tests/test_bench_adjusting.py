"""bench.adjusting's summary on a small hand-made raw dict (no rig): the schema validates, the
figures say what the runs did, and both plots are written."""

from __future__ import annotations

from typing import Any

from bench.adjusting import summarize
from bench.results import document, validate


def _trial(experiment: str, method: str, samples: int | None, region: str, held: list[float], *,
           start: str | None = "reach", reach_reason: str = "", probes: int = 0, seed: int = 0) -> dict[str, Any]:
    mm = [3.0 * v for v in held]
    measured = bool(held)
    return {"seed": seed, "experiment": experiment, "method": method, "adjust_samples": samples,
            "label": "heuristic" if method == "heuristic" else ("reach only" if method == "reach" else
                                                                 f"network {samples}"),
            "region": region, "reach_ok": not reach_reason, "reach_reason": reach_reason,
            "reach_px": held[0] if held and start == "reach" else None, "reach_mm": 40.0,
            "reach_below_target_mm": 55.0 if experiment == "camera" else -25.0, "start": start,
            "adjust_ok": measured and held[-1] <= 4.0, "adjust_reason": "" if measured and held[-1] <= 4.0 else
            "gripper not seen", "steps": max(0, len(held) - 1), "probes": probes,
            "jacobian_from_step": 3 if probes else None, "errors_px": held if measured else None,
            "per_step_source": "sightings" if measured else None,
            "step_px": [*held[:-1], None] if len(held) > 2 else list(held),
            "step_px_true": list(held), "step_mm": list(mm), "held_px": list(held), "held_px_true": list(held),
            "held_mm": list(mm), "final_px": held[-1] if held else None, "final_px_true": held[-1] if held else None,
            "final_mm": mm[-1] if mm else None,
            "steps_to_threshold": next((k for k, v in enumerate(held) if v <= 4.0), None),
            "target_displaced_mm": 0.0, "wall_s": 3.0}


def _raw() -> dict[str, Any]:
    trials = [
        _trial("reference", "reach", None, "centre", [2.5]),
        _trial("corrupted", "heuristic", None, "centre", [10.4, 0.9]),
        _trial("corrupted", "network", 20, "centre", [10.3, 5.0, 1.0]),
        _trial("corrupted", "network", 40, "centre", [10.2, 0.9]),
        _trial("corrupted", "heuristic", None, "left", [12.6, 12.6, 12.6, 12.6], probes=3),
        _trial("corrupted", "network", 20, "left", [12.7, 6.0, 5.5]),
        _trial("corrupted", "network", 40, "left", [], start=None, reach_reason="target out of reach"),
        _trial("camera", "heuristic", None, "centre", [21.3, 21.3, 17.1], start="raised 36 deg", probes=6,
               reach_reason="gripper not seen after reaching"),
        _trial("camera", "network", 20, "centre", [21.4, 6.0, 3.7], start="raised 24 deg",
               reach_reason="gripper not seen after reaching"),
        _trial("camera", "heuristic", None, "left", [], start=None, reach_reason="gripper not seen after reaching"),
    ]
    return {"bench": "adjusting", "schema": 1, "quick": True, "seeds": [0], "regions": ["centre", "left"],
            "threshold_px": 4.0, "max_steps": 8, "reach_samples": 10, "adjust_sizes": [20, 40],
            "camera_adjust_samples": 20, "table_top_below_target_mm": 20.0,
            "corruption": {"fraction": 0.05, "how": "each joint angle times 1 + u"},
            "perturbation": {"left": {"axis": "y", "deg": 4.0}, "right": {"axis": "x", "deg": 4.0}},
            "training": [], "trials": trials, "wall_time_s": 12.0}


def test_summarize_validates_and_plots(tmp_path):
    exp = summarize(_raw(), tmp_path)
    validate(document([exp], True, "t", 2))
    assert exp.key == "adjusting"
    assert exp.plots == ["adjusting-corrupted.png", "adjusting-camera.png"]
    for plot in exp.plots:
        assert (tmp_path / plot).stat().st_size > 0
    by_name = {(f.name, f.unit): f for f in exp.figures}
    # Held after the loop stopped: the heuristic's centre run is at 0.9 px from step 1 on.
    step8 = by_name[("reaching data corrupted by ±5%: heuristic, error after step 8", "px")]
    assert step8.n == 2 and abs(step8.value - (0.9 + 12.6) / 2) < 1e-9
    steps = by_name[("reaching data corrupted by ±5%: network 20, steps to get under 4 px", "steps")]
    assert steps.value == 2 and steps.n == 1 and "1 of 2" in steps.note
    empty = by_name[("reaching data corrupted by ±5%: network 40, final error", "mm")]
    assert empty.n == 1  # the refused reach is left out, and said in the notes
    assert any("network 40: 1 of 2 runs unmeasurable" in note for note in exp.notes)
    assert any("raised" in note for note in exp.notes)
    assert all(f.paper is None for f in exp.figures)  # the paper has only plots for Figures 9 and 12
    assert {f.name for f in exp.figures if f.headline} == {
        "reaching data corrupted by ±5%: heuristic, final error",
        "reaching data corrupted by ±5%: network 40, final error",
        "cameras turned (L 4° about y, R 4° about x): heuristic, final error",
        "cameras turned (L 4° about y, R 4° about x): network 20, final error"}
