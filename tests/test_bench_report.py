"""bench.report on a tiny run: the stereo experiment (seconds, no rig) through the real runner
gives a results.json that follows bench.results' schema, a report.md with our figures beside
the paper's, the plot, and a README whose headline table is rewritten between its markers;
the scheduler's order on fake experiments."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bench import report
from bench.results import Experiment, SchemaError, document, seeds_text, validate

ROOT = Path(__file__).resolve().parent.parent


def test_a_tiny_run_writes_results_that_follow_the_schema(tmp_path):
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "bench.report", "--quick", "--only", "stereo", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    validate(results)
    assert results["quick"] is True and [e["key"] for e in results["experiments"]] == ["stereo"]
    stereo = results["experiments"][0]
    assert any(f["paper"] is not None and f["value"] is not None for f in stereo["figures"])
    for plot in stereo["plots"]:
        assert (out / plot).stat().st_size > 1000
    text = (out / "report.md").read_text()
    assert "| figure | unit | NOVICE (ours) | paper |" in text and stereo["title"] in text
    assert (out / "logs" / "stereo.log").read_text().strip()  # the experiment's own output, kept
    # Rebuilt from its raw file against that run: the report says it re-ran nothing, and keeps the
    # results it was compared with beside it under the name it gives them.
    published = tmp_path / "published.json"
    published.write_text((out / "results.json").read_text())
    again = subprocess.run([sys.executable, "-m", "bench.report", "--quick", "--only", "stereo", "--out", str(out),
                            "--reuse", "--baseline", str(published)],
                           cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert again.returncode == 0, again.stderr[-2000:]
    text = (out / "report.md").read_text()
    assert "rendered from raw files measured earlier, 1 of 1 experiments not re-run" in text.splitlines()[0]
    assert f"`{report.BASELINE_COPY}`" in text and "0 worse" in text
    assert (out / report.BASELINE_COPY).read_text() == published.read_text()


def _scheduled(specs, jobs, fail=()):
    """Run report.schedule on fake experiments; each records who else ran beside it."""
    lock, running, events, outcomes = threading.Lock(), set(), [], {}

    def launch(spec):
        with lock:
            running.add(spec.key)
            events.append((spec.key, frozenset(running)))
        time.sleep(0.05 if spec.key != "training" else 0.15)
        with lock:
            running.discard(spec.key)
        if spec.key in fail:
            raise RuntimeError("boom")
        return 1.0

    def on_done(spec, wall, error):
        outcomes[spec.key] = "ok" if error is None else str(error)

    report.schedule(specs, jobs, launch, on_done)
    return dict(events), outcomes


def test_the_scheduler_keeps_dependencies_and_runs_speed_benchmarks_alone():
    beside, outcomes = _scheduled(list(report.EXPERIMENTS), jobs=2)
    assert set(outcomes) == {s.key for s in report.EXPERIMENTS} and set(outcomes.values()) == {"ok"}
    assert max(len(others) for others in beside.values()) == 2  # two at a time, never more
    for spec in report.EXPERIMENTS:
        if spec.needs_store and spec.key != "training":  # started only after the training ended
            assert "training" not in beside[spec.key]
        if spec.alone:
            assert beside[spec.key] == {spec.key}
    assert "training" in beside["stereo"] or "training" in beside["reaching"]  # no store needed: ran beside it


def test_a_failed_training_skips_what_needs_its_networks():
    _, outcomes = _scheduled(list(report.EXPERIMENTS), jobs=3, fail=("training",))
    for spec in report.EXPERIMENTS:
        expected = "boom" if spec.key == "training" else "skipped: training failed" if spec.needs_store else "ok"
        assert outcomes[spec.key] == expected, spec.key


def test_the_readme_headline_is_rewritten_between_its_markers(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    experiment = Experiment("x", "An experiment", "5.3", [0, 1])
    experiment.add("error", [1.0, 3.0], "px", paper=12.6, headline=True)
    experiment.add("other", [5.0], "mm")
    experiment.plots.append("x.png")
    (out / "x.png").write_bytes(b"png")
    (out / "report.md").write_text("report")
    (out / "results.json").write_text("{}")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{report.HEADLINE_BEGIN}\nold table\n{report.HEADLINE_END}\nrest\n")
    assert report.publish(readme, out, [experiment], "now", quick=False)
    text = readme.read_text()
    assert "old table" not in text and text.startswith("intro\n") and text.endswith("rest\n")
    assert "| error | this rig's px | 2 seeds (0, 1), n = 2 | 2 ± 1.4 | 12.6 (the paper's px) |" in text
    assert "other" not in text and report.PIXEL_SCALES in text
    assert "![x.png](docs/bench/x.png)" in text and (tmp_path / "docs" / "bench" / "x.png").read_bytes() == b"png"
    assert not report.publish(tmp_path / "docs" / "bench" / "report.md", out, [experiment], "now", quick=True)


def test_the_schema_names_what_is_wrong():
    experiment = Experiment("x", "An experiment", "5.3", [0])
    experiment.add("error", [None], "px")  # nothing measured: the note says so
    doc = document([experiment], True, "now", 2)
    validate(doc)
    doc["experiments"][0]["figures"][0]["unit"] = ""
    doc["experiments"][0]["seeds"] = ["zero"]
    with pytest.raises(SchemaError) as bad:
        validate(doc)
    assert "experiments[x].figures[0].unit" in str(bad.value) and "experiments[x].seeds" in str(bad.value)


def test_publish_copies_the_report_its_raw_measurements_and_plots(tmp_path):
    out, root = tmp_path / "out", tmp_path / "repo"
    out.mkdir()
    root.mkdir()
    exp = Experiment("task", "The task", "6", [0], plots=["task-times.png"], source="task.json")
    exp.add("grasped and held (rig truth), all scenes", [1.0], "fraction", headline=True)
    for name, text in (("report.md", "# report"), ("results.json", "{}"), ("task.json", '{"docks": []}'),
                       ("task-times.png", "png")):
        (out / name).write_text(text)
    readme = root / "README.md"
    readme.write_text(f"intro\n{report.HEADLINE_BEGIN}\nold\n{report.HEADLINE_END}\nrest\n")
    assert report.publish(readme, out, [exp], "now", quick=False)
    docs = root / "docs" / "bench"
    assert sorted(p.name for p in docs.iterdir()) == ["report.md", "results.json", "task-times.png", "task.json"]
    (out / report.BASELINE_COPY).write_text('{"experiments": []}')  # the run it was compared with: named beside it
    assert report.publish(readme, out, [exp], "now", quick=False)
    assert (docs / report.BASELINE_COPY).read_text() == '{"experiments": []}'
    text = readme.read_text()
    assert "old" not in text and "grasped and held (rig truth), all scenes" in text and text.endswith("rest\n")


def test_each_section_and_headline_row_says_what_it_is_measured_over():
    exp = Experiment("reaching", "Reaching", "5.3.3", [0, 1, 2])
    exp.basis = "3 seeds (0, 1, 2) × 7 placements"
    exp.over = "3 seeds (0, 1, 2) × 7 placements"
    exp.add("first reach, 63 samples (true image points)", [3.0, 4.0, 4.5], "px", paper=12.6, headline=True)
    exp.add("first reach, 63 samples", [10.0, 12.0, 13.0], "mm", paper=8.4, paper_basis="converted: its 12.6 px",
            headline=True)
    one = Experiment("turning", "Turning", "5.2", [0])  # no basis given: the seeds say it
    one.add("residual", [1.0, 2.0], "deg", headline=True)
    one.add("own", [1.0], "deg", headline=True, over="1 seed (0), 22 turns")
    text = report.markdown([exp, one], quick=False, generated="now")
    assert "Measured over: 3 seeds (0, 1, 2) × 7 placements." in text
    assert "Measured over: 1 seed (0)." in text
    head = text.split("## Headline", 1)[1].split("\n## ", 1)[0]
    assert "| figure | unit | measured over | NOVICE (ours) | paper |" in head
    rows = [line for line in head.splitlines() if line.startswith("| first reach")]
    # Millimetres first, the paper's converted figure labelled so; this rig's px after, beside the paper's px.
    assert rows == [("| first reach, 63 samples | mm | 3 seeds (0, 1, 2) × 7 placements | 11.7 ± 1.5 | "
                     "8.4 (converted: its 12.6 px) |"),
                    ("| first reach, 63 samples (true image points) | this rig's px | 3 seeds (0, 1, 2) × 7 "
                     "placements | 3.83 ± 0.76 | 12.6 (the paper's px) |")]
    assert "| residual | deg | 1 seed (0), n = 2 | 1.5 ± 0.71 |  |" in head
    assert "| own | deg | 1 seed (0), 22 turns | 1 |  |" in head


def test_seeds_text_counts_and_names_them():
    assert seeds_text([0]) == "1 seed (0)"
    assert seeds_text([2, 0, 1]) == "3 seeds (0, 1, 2)"
    assert seeds_text([*range(100, 148), 152, 153]) == "50 seeds (100–147, 152, 153)"
    assert seeds_text([3, 6, 10], "scene") == "3 scenes (3, 6, 10)"
    assert seeds_text([]) == "no seed"


DOCS = ROOT / "docs" / "bench"


def test_every_file_the_published_report_names_is_beside_it():
    text = (DOCS / "report.md").read_text()
    named = set(re.findall(r"`([\w./-]+\.json)`", text)) | set(re.findall(r"\]\(([^)\s]+)\)", text))
    assert report.BASELINE_COPY in named  # the published run it is compared with
    raw = re.findall(r"Raw: `([^`]+)`", text)
    assert len(raw) == len(re.findall(r"^Paper: ", text, re.MULTILINE)) > 0  # every section names its raw file
    for name in named | set(raw):
        assert not Path(name).is_absolute() and ".." not in Path(name).parts, name
        assert (DOCS / name).is_file(), f"report.md names {name}, which is not in docs/bench/"
    results = json.loads((DOCS / "results.json").read_text())
    for experiment in results["experiments"]:
        assert (DOCS / experiment["source"]).is_file(), experiment["source"]
        assert f"Raw: `{experiment['source']}`" in text


def test_the_published_report_gives_each_section_its_seed_count():
    text = (DOCS / "report.md").read_text()
    heads = re.findall(r"^Paper: .*$", text, re.MULTILINE)
    assert heads and all(re.search(r"Measured over: (no seed|\d+ (seeds?|scenes?))\b", h) for h in heads), heads
    assert "several seeds" not in text and "several seeds" not in (ROOT / "README.md").read_text()
