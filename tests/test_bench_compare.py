"""The report's comparison with the published run (bench.results.compare, bench.report): a
figure that got worse in its own direction is found, listed with both values and marked in its
table; one that improved, stayed, or is not judged is not; which way each figure improves."""

from __future__ import annotations

import json

from bench import report
from bench.results import Experiment, compare, direction, document, validate


def _doc(values: dict[str, float | None], key: str = "task") -> dict:
    exp = Experiment(key, "The task", "5.4", [0])
    units = {"grasped and held": "fraction", "robot time": "s", "turn made / turn needed": "ratio",
             "dock jobs run": "jobs", "final error": "mm"}
    for name, value in values.items():
        exp.add(name, [] if value is None else [value], units[name])
    doc = document([exp], quick=False, generated_utc="2026-12-13 10:57 UTC", cpus=2)
    validate(doc)
    return json.loads(json.dumps(doc))  # as read back from results.json


def test_direction_of_the_published_kinds_of_figure():
    assert direction("grasped and held (rig truth), all scenes", "fraction") == "higher"
    assert direction("converged, from rough", "%") == "higher"
    assert direction("first reach, 63 samples, mean of regions (true image points)", "px") == "lower"
    assert direction("e-stop to the wire, arm halt, while arm moves, max", "ms") == "lower"
    assert direction("kill -9: acknowledged training samples lost", "samples") == "lower"
    assert direction("centering, near: turn made / turn needed (truth; 1 exact, over 1 overshoots)",
                     "ratio") == "nearer 1"
    assert direction("line noise 1.0% corrupt + 1.0% drop, both lines: retransmits", "frames or lines") == ""
    assert direction("reaching training samples", "samples") == ""


def test_worse_figures_are_found_in_their_own_direction():
    before = _doc({"grasped and held": 0.9, "robot time": 90.0, "turn made / turn needed": 0.95,
                   "dock jobs run": 10.0, "final error": 5.0})
    now = _doc({"grasped and held": 0.8, "robot time": 80.0, "turn made / turn needed": 1.1,
                "dock jobs run": 50.0, "final error": None})
    changes, missing = compare(before, now)
    assert missing == []
    by_name = {c.name: c for c in changes}
    assert set(by_name) == {"grasped and held", "robot time", "turn made / turn needed", "dock jobs run", "final error"}
    assert by_name["grasped and held"].worse  # higher is better: 0.9 -> 0.8
    assert not by_name["robot time"].worse  # lower is better: 90 -> 80 is better
    assert by_name["turn made / turn needed"].worse  # 0.05 from 1 -> 0.1 from 1
    assert not by_name["dock jobs run"].worse  # not judged
    assert by_name["final error"].worse and by_name["final error"].now is None  # no longer measurable
    assert abs(by_name["grasped and held"].relative - (-1 / 9)) < 1e-12


def test_equal_and_unmatched_figures():
    before = _doc({"grasped and held": 0.9, "robot time": 90.0})
    now = _doc({"grasped and held": 0.9, "final error": 3.0})
    changes, missing = compare(before, now)
    assert [(c.name, c.worse) for c in changes] == [("grasped and held", False)]
    assert missing == [("task", "novice", "robot time", "s")]
    # A published experiment this run did not measure is not "missing": it was not run.
    changes, missing = compare(_doc({"robot time": 90.0}, key="training"), now)
    assert changes == [] and missing == []


def test_the_report_lists_and_marks_what_got_worse_with_both_values():
    before = _doc({"grasped and held": 0.9, "robot time": 90.0})
    now_doc = _doc({"grasped and held": 0.75, "robot time": 95.5})
    exp = Experiment("task", "The task", "5.4", [0])
    exp.add("grasped and held", [0.75], "fraction", headline=True)
    exp.add("robot time", [95.5], "s")
    changes, missing = compare(before, now_doc)
    text = report.markdown([exp], quick=False, generated="now", changes=changes, missing=missing, baseline=before)
    section = text.split("## Worse than the published run", 1)[1].split("\n## ", 1)[0]
    assert "| task | grasped and held | novice | fraction | higher | 0.9 | 0.75 | -17 % |" in section
    assert "| task | robot time | novice | s | lower | 90 | 95.5 | +6 % |" in section
    assert "2 worse" in section
    assert text.count("**(worse; published 0.9)**") == 2  # the headline table and the experiment's
    better = report.markdown([exp], quick=False, generated="now", changes=compare(now_doc, now_doc)[0],
                             baseline=now_doc)
    assert "0 worse" in better and "**(worse" not in better


def test_a_renamed_figure_is_compared_under_the_name_it_had():
    before = _doc({"robot time": 90.0})
    exp = Experiment("task", "The task", "5.4", [0])
    exp.add("loading the store, robot time", [95.5], "s", was="robot time")
    changes, missing = compare(before, json.loads(json.dumps(document([exp], False, "now", 2))))
    assert missing == [] and [(c.name, c.before, c.now, c.worse) for c in changes] == [
        ("loading the store, robot time", 90.0, 95.5, True)]
    text = report.markdown([exp], quick=False, generated="now", changes=changes, missing=missing, baseline=before)
    assert "| loading the store, robot time | s | 95.5 **(worse; published 90)** |  |" in text
