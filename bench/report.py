"""``make bench`` / ``make bench-quick``: run the experiments, then write ``bench/out/results.json``
(the schema of ``bench.results``), the plots and ``bench/out/report.md``, which puts each of our
figures beside the paper's and the peers'.

Each experiment is a module run as ``python -m bench.<module> [--quick] --out DIR`` in its own
process (one that crashes cannot skew the next); it writes its raw measurements to
``DIR/<key>.json`` and its ``summarize(raw, out_dir)`` turns them into a
``bench.results.Experiment`` (figures, plots). ``--only`` picks experiments, ``--reuse`` skips
running one whose raw file exists (to rebuild the report), ``--readme`` copies the report,
results.json, the raw files, the baseline and the plots to ``docs/bench/`` and rewrites the
README's headline table between its ``<!-- bench:headline -->`` markers.

The report compares every figure with the published run (``--baseline``, by default the
committed ``docs/bench/results.json`` as it is before this run publishes over it, kept beside
the report as ``baseline.json``): a figure that got worse in its own direction
(``bench.results.direction``) is marked in its table and listed, with both values, in the
section "Worse than the published run".

Experiments run ``--jobs`` at a time (default 2: each keeps about 0.6 of a core busy, the rest
of its time the rig's clock waits on robot time), each one's output going to
``OUT/logs/<key>.log``; one that needs the trained networks starts once ``training`` has made
them, and the ones that measure speed (``daemon``, ``speed``) or robot time at time scale 1
(``realtime``) run last and alone, so no other experiment's load is in their figures.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import json
import logging
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, replace
from pathlib import Path

from tqdm import tqdm

from bench.results import WHAT_WORSE_MEANS, Change, Experiment, Figure, compare, document, seeds_text, validate

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / "bench" / "out"
PUBLISHED = ROOT / "docs" / "bench" / "results.json"
HEADLINE_BEGIN, HEADLINE_END = "<!-- bench:headline -->", "<!-- /bench:headline -->"
BASELINE_COPY = "baseline.json"  # the published results this run is compared with, kept beside the report
# Every px figure is in this rig's pixels: the unit column says so (the paper's are 4-5 times smaller).
RIG_PX = "this rig's px"


@dataclass(frozen=True)
class Spec:
    key: str  # its raw file is <key>.json
    module: str
    quick_args: tuple[str, ...] = ("--quick",)
    full_args: tuple[str, ...] = ()
    needs_store: bool = False  # given --data-dir: the trained networks the run shares (bench.common)
    alone: bool = False  # measures speed or real-time robot time: runs last, with nothing else running
    expected_s: float = 60.0  # rough --quick wall time: the longest start first, so the run ends sooner
    full_s: float | None = None  # rough full-run wall time where its order differs (task: 50 docks); else expected_s


# In the report's order. They run as ``schedule`` decides: the training first (most of the
# others load what it trained), beside it what needs no networks, the longest first.
EXPERIMENTS: tuple[Spec, ...] = (
    Spec("training", "bench.training", needs_store=True, expected_s=135),  # trains the shared store (once)
    Spec("task", "bench.task", needs_store=True, expected_s=35, full_s=900),  # 50 docks in the full run
    Spec("realtime", "bench.realtime", alone=True, expected_s=300, full_s=360),  # trains its own, at time scale 1
    Spec("adaptation", "bench.adaptation", needs_store=True, expected_s=105, full_s=430),
    Spec("reconfiguration", "bench.reconfiguration", needs_store=True, expected_s=460, full_s=900),
    Spec("turning", "bench.turning", needs_store=True, expected_s=50, full_s=100),
    Spec("stereo", "bench.stereo", expected_s=1),
    Spec("noise_floor", "bench.noise_floor", expected_s=25),
    Spec("reaching", "bench.reaching", expected_s=225, full_s=690),
    Spec("adjusting", "bench.adjusting", needs_store=True, expected_s=140, full_s=880),
    Spec("calibrated", "bench.calibrated", needs_store=True, expected_s=80, full_s=120),
    Spec("servoing", "bench.servoing", needs_store=True, expected_s=155, full_s=290),
    Spec("reliability", "bench.reliability", needs_store=True, expected_s=90, full_s=490),
    Spec("daemon", "bench.daemon", alone=True, expected_s=140),
    Spec("estop", "bench.estop", alone=True, expected_s=150, full_s=400),
    Spec("device_loss", "bench.device_loss", alone=True, expected_s=40, full_s=100),
    Spec("fleet", "bench.fleet", alone=True, expected_s=40, full_s=60),
    Spec("soak", "bench.soak", needs_store=True, alone=True, expected_s=200, full_s=900),
    Spec("speed", "bench.speed", alone=True, expected_s=2),
)


def run(spec: Spec, quick: bool, out: Path, store: Path) -> float:
    """Run one experiment's module, its output to ``out/logs/<key>.log``; its wall time in
    seconds. Raises on a non-zero exit, quoting the log's end."""
    args = [sys.executable, "-m", spec.module, *(spec.quick_args if quick else spec.full_args), "--out", str(out)]
    if spec.needs_store:
        args += ["--data-dir", str(store)]
    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    log_file = logs / f"{spec.key}.log"
    started = time.monotonic()
    with log_file.open("w") as sink:
        code = subprocess.run(args, cwd=ROOT, check=False, stdout=sink, stderr=subprocess.STDOUT).returncode
    if code:
        tail = "".join(log_file.read_text(errors="replace").splitlines(keepends=True)[-15:])
        raise RuntimeError(f"{spec.module} exited with {code}; {log_file} ends:\n{tail}")
    return time.monotonic() - started


def schedule(specs: list[Spec], jobs: int, launch: Callable[[Spec], float | None],
             on_done: Callable[[Spec, float | None, BaseException | None], None], quick: bool = True) -> None:
    """Run ``launch(spec)`` for every spec, up to ``jobs`` at once, the longest expected first:
    a spec that needs the store waits for ``training`` (when it is among ``specs``) to
    succeed, and is skipped with an error if it failed; ``alone`` specs run after every other
    one, one at a time. Each outcome goes to ``on_done(spec, wall_s, error)`` as it comes.
    "Longest" is ``expected_s`` for a quick run, ``full_s`` (where given) for a full one."""
    training_pending = any(s.key == "training" for s in specs)
    training_failed = False
    def expected(spec: Spec) -> float:
        return spec.expected_s if quick or spec.full_s is None else spec.full_s

    waiting = sorted((s for s in specs if not s.alone), key=lambda s: (s.key != "training", -expected(s)))
    last = [s for s in specs if s.alone]
    running: dict[Future[float | None], Spec] = {}
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        while waiting or last or running:
            for spec in list(waiting):
                if len(running) >= max(1, jobs):
                    break
                if spec.needs_store and training_failed:
                    waiting.remove(spec)
                    on_done(spec, None, RuntimeError("skipped: training failed"))
                elif not (spec.needs_store and training_pending) or spec.key == "training":
                    waiting.remove(spec)
                    running[pool.submit(launch, spec)] = spec
            if not waiting and not running and last:
                spec = last.pop(0)
                if spec.needs_store and training_failed:  # alone, and needing the networks too (soak)
                    on_done(spec, None, RuntimeError("skipped: training failed"))
                    continue
                running[pool.submit(launch, spec)] = spec
            if not running:
                continue
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                spec = running.pop(future)
                error = future.exception()
                if spec.key == "training":
                    training_pending, training_failed = False, error is not None
                on_done(spec, None if error else future.result(), error)


def summarize(spec: Spec, out: Path, wall_s: float | None) -> Experiment:
    raw = json.loads((out / f"{spec.key}.json").read_text())
    experiment: Experiment = importlib.import_module(spec.module).summarize(raw, out)
    experiment.source = f"{spec.key}.json"
    if wall_s is not None:
        experiment.wall_s = wall_s
    return experiment


def _number(value: float) -> str:
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"


Worse = dict[tuple[str, str, str, str], Change]  # (experiment, method, name, unit) -> a figure that got worse


def _cell(figure: Figure | None, worse: Change | None = None) -> str:
    if figure is None:
        return ""
    if figure.value is None:
        text = f"— ({figure.note})" if figure.note else "—"
    else:
        text = _number(figure.value)
        if figure.spread is not None:
            text += f" ± {figure.spread:.2g}"
    if worse is not None and worse.before is not None:
        text += f" **(worse; published {_number(worse.before)})**"
    return text


def unit_label(unit: str) -> str:
    """The unit column: ``px`` says whose pixels they are."""
    return RIG_PX if unit == "px" else unit


def paper_cell(figure: Figure | None) -> str:
    """The paper column: its figure; for a px row, marked as the paper's own pixels; for one the
    paper does not print in this unit, how it was had (``paper_basis``: converted)."""
    if figure is None or figure.paper is None:
        return ""
    text = f"{figure.paper:.3g}"
    if figure.paper_basis:
        return f"{text} ({figure.paper_basis})"
    return f"{text} (the paper's px)" if figure.unit == "px" else text


def measured_over(figure: Figure) -> str:
    """The headline's "measured over" cell: the figure's own ``over``, else how many seeds and
    measurements it has."""
    if figure.over:
        return figure.over
    return f"{seeds_text(figure.seeds)}, n = {figure.n}" if figure.n is not None else seeds_text(figure.seeds)


def worse_than(changes: list[Change]) -> Worse:
    """The changes that are worse, by figure."""
    return {(c.experiment, c.method, c.name, c.unit): c for c in changes if c.worse}


def table(experiment: Experiment, names: list[str] | None = None, worse: Worse | None = None,
          over: bool = False) -> list[str]:
    """Markdown rows: one per figure name, NOVICE and the paper, then one column per peer; a
    figure in ``worse`` carries its published value; with ``over``, a column after the unit
    says what each row is measured over (``measured_over`` of NOVICE's figure, else the first)."""
    worse = worse or {}
    rows: dict[tuple[str, str], dict[str, Figure]] = {}
    peers: list[str] = []
    for figure in experiment.figures:
        if names is not None and figure.name not in names:
            continue
        rows.setdefault((figure.name, figure.unit), {})[figure.method] = figure
        if figure.method != "novice" and figure.method not in peers:
            peers.append(figure.method)
    header = ["figure", "unit", *(["measured over"] if over else []), "NOVICE (ours)", "paper", *peers]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (name, unit), by_method in rows.items():
        ours = by_method.get("novice")
        paper = next((f for f in by_method.values() if f.paper is not None), None)
        def mark(method: str) -> Change | None:
            return worse.get((experiment.key, method, name, unit))  # noqa: B023 - called at once, within this iteration

        basis = [measured_over(ours or next(iter(by_method.values())))] if over else []
        cells = [name, unit_label(unit), *basis, _cell(ours, mark("novice")), paper_cell(paper)]
        cells += [_cell(by_method.get(peer), mark(peer)) for peer in peers]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def headline(experiments: list[Experiment], worse: Worse | None = None) -> list[str]:
    """The figures marked headline, across experiments, each row saying what it is measured
    over (the figure's ``over``, else its experiment's). Within an experiment the px rows come
    last: millimetres (rig truth) first, this rig's pixels after."""
    chosen = Experiment("headline", "Headline", "-", [])
    for e in experiments:
        mine = [replace(f, over=f.over or e.over) for f in e.figures if f.headline]
        chosen.figures += sorted(mine, key=lambda f: f.unit == "px")  # stable: the experiment's order otherwise
    # The headline table is one pseudo-experiment: re-key the worse figures to it.
    by_figure = {(key[1], key[2], key[3]): c for key, c in (worse or {}).items()
                 if any(f.headline and f.method == key[1] and f.name == key[2] and f.unit == key[3]
                        for e in experiments if e.key == key[0] for f in e.figures)}
    marks = {("headline", *key): c for key, c in by_figure.items()}
    return table(chosen, worse=marks, over=True) if chosen.figures else []


# Said above the headline table (and the README's): why its px rows are not the comparison.
PIXEL_SCALES = ("Accuracy is in millimetres by the rig's truth first; the rows in px that follow are this rig's "
                "pixels, about four times the paper's: near 3 mm each at the docked target (the reaching section "
                "gives this run's ratio) against the paper's 0.67 mm (its own 15 px ≈ 10 mm, under Table 1). So a "
                "px row does not compare like with like; the mm rows do, the paper's mm being its px converted by "
                "that scale (the paper column says so where it is). \"measured over\" is how many seeds, scenes "
                "and placements each row's figure comes from, from the raw files.")


def worse_section(changes: list[Change], missing: list[tuple[str, str, str, str]], baseline: dict | None,
                  baseline_name: str = BASELINE_COPY) -> list[str]:
    """The section "Worse than the published run": every figure that got worse, both values."""
    lines = ["## Worse than the published run", ""]
    if baseline is None:
        return lines + [f"No published run to compare with ({baseline_name} not found).", ""]
    worse = [c for c in changes if c.worse]
    judged = [c for c in changes if c.better and c.before is not None]
    run = "quick" if baseline.get("quick") else "full"
    where = ("its results.json, kept beside this file" if baseline_name == BASELINE_COPY
             else "its results.json")
    lines += [f"Compared with the published {run} run of {baseline.get('generated_utc', '?')} ({where}: "
              f"`{baseline_name}`): "
              f"{len(changes)} figures in both, {len(judged)} of them judged (the others are counts of trials "
              f"or settings, not results), {len(worse)} worse. Worse means: "
              + "; ".join(f"{k}: {v}" for k, v in WHAT_WORSE_MEANS.items())
              + "; or no longer measurable. Every difference is listed, however small: the spread column of "
              "each experiment's table says which are within the noise.", ""]
    if worse:
        lines += ["| experiment | figure | method | unit | better | published | now | change |",
                  "|---|---|---|---|---|---|---|---|"]
        for c in worse:
            now = "— (not measured)" if c.now is None else _number(c.now)
            change = "" if c.relative is None else f"{100 * c.relative:+.0f} %"
            lines.append(f"| {c.experiment} | {c.name} | {c.method} | {c.unit} | {c.better} | "
                         f"{_number(c.before) if c.before is not None else '—'} | {now} | {change} |")
        lines.append("")
    if missing:
        lines += [f"{len(missing)} published figures of these experiments are not in this run (renamed, or "
                  "measured only in the other kind of run): "
                  + "; ".join(f"{k[0]}: {k[2]} ({k[1]}, {k[3]})" for k in missing[:40])
                  + (" ..." if len(missing) > 40 else ""), ""]
    return lines


def markdown(experiments: list[Experiment], quick: bool, generated: str, changes: list[Change] | None = None,
             missing: list[tuple[str, str, str, str]] | None = None, baseline: dict | None = None,
             baseline_name: str = BASELINE_COPY) -> str:
    lines = [f"# NOVICE benchmark report ({'quick' if quick else 'full'} run, {generated})", "",
             "Every figure is measured on the PyBullet rig through the real drivers, with all of its realism on",
             "(`simrig.scene.Realism`'s defaults: the arm stops on a collision until cleared, the cameras run on",
             "their own clock, the images have lighting, gains, noise, JPEG and distractors, the platform slips",
             "and its bumper has travel); the paper's figures are quoted from `../shared/paper/novice-paper.txt`.",
             "Raw measurements: the `*.json` beside this file; the schema: `bench/results.py`.", ""]
    worse = worse_than(changes or [])
    head = headline(experiments, worse)
    if head:
        lines += ["## Headline", "", PIXEL_SCALES, "", *head, ""]
    lines += worse_section(changes or [], missing or [], baseline, baseline_name)
    for experiment in experiments:
        basis = experiment.basis or seeds_text(experiment.seeds)
        wall = f"; {experiment.wall_s:.0f} s wall" if experiment.wall_s is not None else ""
        lines += [f"## {experiment.title}", "",
                  (f"Paper: {experiment.paper_section}. Measured over: {basis}{wall}. Raw: `{experiment.source}`."), "",
                  *table(experiment, worse=worse), ""]
        lines += [f"- {note}" for note in experiment.notes]
        lines += [f"![{plot}]({plot})" for plot in experiment.plots]
        lines.append("")
    return "\n".join(lines)


def publish(readme: Path, out: Path, experiments: list[Experiment], generated: str, quick: bool,
            worse: Worse | None = None) -> bool:
    """Copy the report, results.json, each experiment's raw measurements and the published
    results it was compared with (the report cites them beside it) and the plots to
    ``docs/bench/`` beside ``readme`` (the committed copy: ``bench/out`` is not) and rewrite
    the README's headline table and plot list between its markers; False if the README has
    no markers."""
    docs = readme.parent / "docs" / "bench"
    docs.mkdir(parents=True, exist_ok=True)
    raw = [e.source for e in experiments if e.source and (out / e.source).is_file()]
    compared = [BASELINE_COPY] if (out / BASELINE_COPY).is_file() else []  # the report names it beside itself
    for name in ("report.md", "results.json", *raw, *compared, *(p for e in experiments for p in e.plots)):
        shutil.copyfile(out / name, docs / name)
    text = readme.read_text()
    pattern = re.compile(re.escape(HEADLINE_BEGIN) + ".*?" + re.escape(HEADLINE_END), re.DOTALL)
    if not pattern.search(text):
        return False
    run = "make bench-quick" if quick else "make bench"
    plots = [f"![{p}](docs/bench/{p})" for e in experiments for p in e.plots[:1]]
    body = "\n".join([HEADLINE_BEGIN,
                      (f"*From `{run}` ({generated}); the whole report with every figure: "
                       "[docs/bench/report.md](docs/bench/report.md).*"),
                      "", PIXEL_SCALES, "", *headline(experiments, worse), "", *plots, HEADLINE_END])
    readme.write_text(pattern.sub(lambda _: body, text))
    return True


def _earlier_wall_times(results: Path) -> dict[str, float]:
    """Each experiment's wall time in an earlier results.json (kept when its raw file is reused)."""
    try:
        return {e["key"]: e["wall_s"] for e in json.loads(results.read_text())["experiments"]
                if e.get("wall_s") is not None}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _own_wall_time(raw: Path, earlier: float | None) -> float | None:
    """A reused raw file's own wall time when it records one (it may come from another run
    than the earlier results.json, as a task run made apart), else the earlier figure."""
    try:
        own = json.loads(raw.read_text()).get("wall_s")
    except (OSError, ValueError, AttributeError):
        return earlier
    return float(own) if isinstance(own, (int, float)) else earlier


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer seeds and scenes (make bench-quick)")
    parser.add_argument("--only", nargs="+", metavar="KEY", choices=[s.key for s in EXPERIMENTS],
                        help="these experiments only")
    parser.add_argument("--reuse", action="store_true", help="do not re-run an experiment whose raw file exists")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--store", type=Path, help="the shared trained networks (default OUT/store; trained once "
                                                     "when empty)")
    parser.add_argument("--readme", type=Path, help="publish to docs/bench/ and rewrite this README's headline table")
    parser.add_argument("--baseline", type=Path, default=PUBLISHED,
                        help="the published results.json to compare with (default docs/bench/results.json, read "
                             "before this run publishes over it)")
    parser.add_argument("--jobs", type=int, default=2, help="experiments run at once (default 2; the speed "
                                                             "benchmarks always run alone)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    baseline_text = ""
    try:  # read now: --readme overwrites it at the end
        baseline_text = args.baseline.read_text()
        baseline = json.loads(baseline_text)
    except (OSError, ValueError) as exc:
        log.warning("no published run to compare with (%s): %s", args.baseline, exc)
        baseline = None
    specs = [s for s in EXPERIMENTS if args.only is None or s.key in args.only]
    args.out.mkdir(parents=True, exist_ok=True)
    if baseline is None:
        (args.out / BASELINE_COPY).unlink(missing_ok=True)
    else:  # the report names it beside itself (publish copies it on)
        (args.out / BASELINE_COPY).write_text(baseline_text)
    earlier = _earlier_wall_times(args.out / "results.json") if args.reuse else {}
    store = args.store or args.out / "store"
    walls: dict[str, float | None] = {}
    failed: list[str] = []
    reused: list[str] = []
    started = time.monotonic()

    def launch(spec: Spec) -> float | None:
        raw = args.out / f"{spec.key}.json"
        if args.reuse and raw.exists():
            reused.append(spec.key)
            return _own_wall_time(raw, earlier.get(spec.key))
        progress.write(f"{time.monotonic() - started:6.0f} s  start  {spec.key} ({spec.module}; log: "
                       f"{args.out / 'logs' / (spec.key + '.log')})")
        return run(spec, args.quick, args.out, store)

    def on_done(spec: Spec, wall: float | None, error: BaseException | None) -> None:
        if error is None:
            walls[spec.key] = wall
            progress.write(f"{time.monotonic() - started:6.0f} s  done   {spec.key}"
                           + ("" if wall is None else f" in {wall:.0f} s"))
        else:
            failed.append(spec.key)
            log.error("%s failed: %s", spec.key, error)
        progress.update()

    with tqdm(total=len(specs), unit="experiment", dynamic_ncols=True) as progress:
        schedule(specs, args.jobs, launch, on_done, quick=args.quick)
    experiments = []
    for spec in specs:
        if spec.key not in walls:
            continue
        try:
            experiments.append(summarize(spec, args.out, walls[spec.key]))
        except Exception as exc:  # noqa: BLE001 - one failed experiment must not lose the others
            log.error("%s failed: %s", spec.key, exc)
            failed.append(spec.key)
    generated = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    doc = document(experiments, args.quick, generated, os.cpu_count())
    validate(doc)
    (args.out / "results.json").write_text(json.dumps(doc, indent=2))
    changes, missing = compare(baseline, doc) if baseline is not None else ([], [])
    # The report's date is when it was written; one rebuilt from raw files (--reuse) says so.
    when = generated
    if reused:
        when += (f"; rendered from raw files measured earlier, {len(reused)} of {len(specs)} experiments "
                 "not re-run")
    (args.out / "report.md").write_text(markdown(experiments, args.quick, when, changes, missing, baseline))
    worse = worse_than(changes)
    if worse:
        log.warning("%d figures worse than the published run (report.md: \"Worse than the published run\")",
                    len(worse))
    if args.readme is not None and not publish(args.readme, args.out, experiments, when, args.quick, worse):
        log.warning("%s has no %s ... %s markers: not updated", args.readme, HEADLINE_BEGIN, HEADLINE_END)
    log.info("written: %s, %s (%d experiments, %.0f s wall)", args.out / "results.json", args.out / "report.md",
             len(experiments), time.monotonic() - started)
    if failed:
        log.error("failed: %s", ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
