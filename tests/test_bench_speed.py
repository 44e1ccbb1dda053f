"""bench.speed's summary follows the report's schema and draws its plot (hand-made raw data)."""

from __future__ import annotations

from bench import speed
from bench.results import document, validate


def test_speed_summary_follows_the_schema(tmp_path):
    raw = {"quick": True, "wall_s": 3.0,
           "vision": {"median_ms": 0.6, "p99_ms": 1.3, "pairs_timed": 30,
                      "per_scene_ms": {"docked": {"median": 0.6, "p90": 0.9}, "away": {"median": 0.2, "p90": 0.3}}},
           "networks": {"reaching": {"sizes": [4, 8, 3], "predict_us": 9.0, "train_step_us": 20.0},
                        "centering": {"sizes": [2, 4, 1], "predict_us": 8.0, "train_step_us": 19.0}}}
    experiment = speed.summarize(raw, tmp_path)
    validate(document([experiment], True, "now", 2))
    by_name = {f.name: f for f in experiment.figures}
    assert by_name["reaching (4-8-3) predict, median"].value == 9.0
    assert by_name["reaching (4-8-3) predict, median"].headline
    assert (tmp_path / "speed.png").stat().st_size > 1000
