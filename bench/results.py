"""The one schema of ``bench/out/results.json``: every experiment's figures, each with its unit,
the seeds it was measured over, and the paper's value beside it where the paper has one.

::

    {"schema": 1, "generated_utc": "...", "quick": true,
     "machine": {"cpus": 2, "python": "3.11.9", "platform": "..."},
     "experiments": [
       {"key": "reaching", "title": "...", "paper_section": "5.3.3, Table 1, Figure 6",
        "seeds": [0], "wall_s": 240.0, "source": "reaching.json", "plots": ["reaching.png"],
        "notes": ["..."],
        "figures": [
          {"name": "first-reach error, 63 samples, mean of the regions", "method": "novice",
           "value": 2.7, "unit": "px", "seeds": [0], "n": 7, "spread": null, "paper": 12.6,
           "note": "", "headline": true, "better": "lower"}]}]}

A figure's ``method`` is ``novice`` (ours) or the peer that produced it (``calibrated``,
``broyden``, ``linear``, ...); ``value`` is null when nothing could be measured (``note``
says why); ``spread`` is the standard deviation over seeds (null with one seed); ``n`` how
many measurements the value summarises; ``paper`` the paper's figure for the same quantity;
``headline`` puts it in the report's headline table; ``better`` which way is an improvement:
``"lower"``, ``"higher"``, ``"nearer 1"`` (a ratio whose ideal is 1) or ``""`` (not judged:
a count of trials, a setting, an injected fault's count). ``Experiment.add`` fills it from
``direction`` when the experiment does not say; ``compare`` uses it to find the figures that
got worse than in an earlier (the published) document. Optional: ``paper_basis`` says how the
paper's figure was had when the paper does not print it so (its px converted to mm by its own
15 px ≈ 10 mm: ``paper_px_to_mm``); ``over`` what the value is measured over (seeds, scenes,
placements; the experiment's ``over`` when empty, its ``basis`` the longer form for its
section); ``was`` the name an earlier run gave the figure, which ``compare`` also matches.
Plots and sources are file names relative to the results file.
"""

from __future__ import annotations

import math
import platform
import statistics
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

SCHEMA_VERSION = 1


class SchemaError(ValueError):
    """A results document that does not follow the schema (the message lists every problem)."""


@dataclass
class Figure:
    name: str
    value: float | None
    unit: str
    seeds: list[int]
    method: str = "novice"
    n: int | None = None
    spread: float | None = None
    paper: float | None = None
    note: str = ""
    headline: bool = False  # shown in the report's (and the README's) headline table
    better: str = ""  # "lower", "higher", "nearer 1" or "" (not judged); see direction()
    paper_basis: str = ""  # how ``paper`` was had when the paper does not print it so (a unit conversion)
    over: str = ""  # what the value is measured over (seeds, scenes, placements); else the experiment's
    was: str = ""  # the name an earlier (published) run gave this figure: compare() matches it too


@dataclass
class Experiment:
    key: str
    title: str
    paper_section: str
    seeds: list[int]
    figures: list[Figure] = field(default_factory=list)
    plots: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    wall_s: float | None = None
    source: str | None = None
    basis: str = ""  # what its figures are measured over (how many seeds, scenes, placements), from the raw data
    over: str = ""  # the same, short, for its rows in the headline table (a figure's own ``over`` wins)

    def add(self, name: str, values: Iterable[float | None], unit: str, seeds: list[int] | None = None,
            method: str = "novice", paper: float | None = None, note: str = "",
            headline: bool = False, better: str | None = None, paper_basis: str = "", over: str = "",
            was: str = "") -> Figure:
        """A figure from measurements: their mean, their spread over seeds, how many; which way
        is better from ``direction`` unless ``better`` says."""
        measured = [float(v) for v in values if v is not None and math.isfinite(float(v))]
        figure = Figure(name=name, value=statistics.fmean(measured) if measured else None, unit=unit,
                        seeds=list(self.seeds if seeds is None else seeds), method=method, n=len(measured),
                        spread=statistics.stdev(measured) if len(measured) > 1 else None, paper=paper,
                        note=note or ("" if measured else "nothing measurable"), headline=headline,
                        better=direction(name, unit) if better is None else better, paper_basis=paper_basis,
                        over=over, was=was)
        self.figures.append(figure)
        return figure


# The paper's own scale, under its Table 1: "15 pixels correspond to approximately 10 mm" (its
# pixel is about 0.67 mm at the gripper; this rig's is about 3 mm at the docked target).
PAPER_PX_PER_10_MM = 15.0


def paper_px_to_mm(px: float) -> float:
    """A figure the paper gives in its pixels, in mm by its own 15 px ≈ 10 mm (to 0.1 mm, the
    precision of its table): Table 1's 21.7 / 16.3 / 12.6 / 11.7 px are 14.5 / 10.9 / 8.4 / 7.8 mm."""
    return round(px * 10.0 / PAPER_PX_PER_10_MM, 1)


def paper_mm_basis(px: float) -> str:
    """The ``paper_basis`` of a figure ``paper_px_to_mm(px)``: says it is converted, and from what."""
    return f"converted: the paper's {px:g} px at its 15 px ≈ 10 mm"


def seeds_text(seeds: Iterable[int], noun: str = "seed") -> str:
    """``3 seeds (0, 1, 2)``, ``1 seed (0)``, ``50 seeds (100–147, 152, 153)``: how many, and
    which (runs of more than three consecutive seeds shortened); ``no seed`` when there are none."""
    values = sorted({int(s) for s in seeds})
    if not values:
        return f"no {noun}"
    runs: list[list[int]] = []
    for value in values:
        if runs and value == runs[-1][-1] + 1:
            runs[-1].append(value)
        else:
            runs.append([value])
    which = ", ".join(f"{r[0]}–{r[-1]}" if len(r) > 3 else ", ".join(map(str, r)) for r in runs)
    return f"{len(values)} {noun}{'' if len(values) == 1 else 's'} ({which})"


BETTER = ("lower", "higher", "nearer 1", "")
WHAT_WORSE_MEANS = {"lower": "higher than published (lower is better)",
                    "higher": "lower than published (higher is better)",
                    "nearer 1": "further from 1 than published (1 is ideal)"}

# Which way a figure improves, from its name and unit, for the figures whose experiment does not
# say (the first rule that matches wins). Not judged: what the experiment sets or counts rather
# than achieves (trials run, faults injected, retransmits caused by them, samples collected).
_NOT_JUDGED = ("tried", "dock jobs run", "restarts", "kill -9 of the daemon", "training samples", "images taken",
               "estimated z", "start error", "retransmits", "corruptions detected", "rate (configured",
               "angle per pixel", "samples kept")
_LOWER_FIRST = ("lost", "did not load")  # in a figure whose name also has a not-judged word
_HIGHER = ("grasped", "converged", "completed", "navigated exactly", "runs under", "found", "success")
_LOWER = ("error", "time", "jitter", "lateness", "overrun", "p99", "p50", "median", "max", "cpu", "rss",
          "failures", "lost", "collision", "pushed", "wrong", "not refused", "anything but", "still moving",
          "did not load", "moving once", "moves", "motions", "reach attempts", "adjusting steps", "rotations",
          "operations", "distance driven", "sequences before", "rms", "unseen", "not seen", "fell back",
          "closest", "steps to", "refused", "missed", "failed", "predict", "training step", "frame age",
          "stale", "late", "dropped", "back-offs", "bumper", "residual", "first reach")


def direction(name: str, unit: str) -> str:
    """Which way the figure ``name`` (in ``unit``) improves: ``"lower"``, ``"higher"``,
    ``"nearer 1"`` or ``""`` (not judged), by the rules above."""
    text = name.lower()
    if "turn made / turn needed" in text:
        return "nearer 1"
    if any(word in text for word in _LOWER_FIRST):
        return "lower"
    if any(word in text for word in _NOT_JUDGED):
        return ""
    if any(word in text for word in _HIGHER):
        return "higher"
    if any(word in text for word in _LOWER):
        return "lower"
    if unit in ("ms", "µs", "s", "min", "px", "mm"):  # a duration, or a distance from where it should be
        return "lower"
    return ""


@dataclass(frozen=True)
class Change:
    """A figure measured both now and in an earlier document."""

    experiment: str
    name: str
    method: str
    unit: str
    better: str
    before: float | None
    now: float | None

    @property
    def worse(self) -> bool:
        """Worse than before in the figure's own direction, or no longer measurable."""
        if self.before is None or not self.better:
            return False
        if self.now is None:
            return True
        # A relative tolerance of 1e-9 so that a figure re-read from JSON never counts as changed.
        tol = 1e-9 * max(abs(self.before), abs(self.now), 1e-12)
        if self.better == "lower":
            return self.now > self.before + tol
        if self.better == "higher":
            return self.now < self.before - tol
        return abs(self.now - 1.0) > abs(self.before - 1.0) + tol

    @property
    def relative(self) -> float | None:
        """(now - before) / |before|, None when either is missing or before is 0."""
        if self.before is None or self.now is None or self.before == 0:
            return None
        return (self.now - self.before) / abs(self.before)


def _figure_key(experiment: str, figure: dict[str, Any]) -> tuple[str, str, str, str]:
    return experiment, figure["method"], figure["name"], figure["unit"]


def compare(before: dict[str, Any], now: dict[str, Any]) -> tuple[list[Change], list[tuple[str, str, str, str]]]:
    """Every figure of ``now`` also in ``before`` (same experiment, method, name and unit), as a
    Change, in ``now``'s order; and the keys of the figures ``before`` has that ``now`` lacks.
    A figure's direction is the one it carries now, else the one it carried before, else
    ``direction``'s."""
    earlier = {_figure_key(e["key"], f): f for e in before.get("experiments", []) for f in e.get("figures", [])}
    changes, seen = [], set()
    for exp in now.get("experiments", []):
        for fig in exp.get("figures", []):
            key = _figure_key(exp["key"], fig)
            if key not in earlier and fig.get("was"):  # renamed since: matched by the name it had then
                key = _figure_key(exp["key"], {**fig, "name": fig["was"]})
            old = earlier.get(key)
            if old is None or key in seen:
                continue
            seen.add(key)
            better = fig.get("better") or old.get("better") or direction(fig["name"], fig["unit"])
            changes.append(Change(exp["key"], fig["name"], fig["method"], fig["unit"], better,
                                  old.get("value"), fig.get("value")))
    measured_now = {e["key"] for e in now.get("experiments", [])}
    missing = [k for k in earlier if k not in seen and k[0] in measured_now]
    return changes, missing


def document(experiments: list[Experiment], quick: bool, generated_utc: str, cpus: int | None) -> dict[str, Any]:
    return {"schema": SCHEMA_VERSION, "generated_utc": generated_utc, "quick": quick,
            "machine": {"cpus": cpus, "python": platform.python_version(), "platform": platform.platform()},
            "experiments": [asdict(e) for e in experiments]}


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def validate(doc: Any) -> None:
    """Raise SchemaError naming every place ``doc`` departs from the schema."""
    problems: list[str] = []

    def need(ok: bool, where: str, what: str) -> bool:
        if not ok:
            problems.append(f"{where}: {what}")
        return ok

    if not need(isinstance(doc, dict), "document", "must be an object"):
        raise SchemaError("; ".join(problems))
    need(doc.get("schema") == SCHEMA_VERSION, "schema", f"must be {SCHEMA_VERSION}")
    need(isinstance(doc.get("generated_utc"), str), "generated_utc", "must be a string")
    need(isinstance(doc.get("quick"), bool), "quick", "must be true or false")
    need(isinstance(doc.get("machine"), dict), "machine", "must be an object")
    experiments = doc.get("experiments")
    if need(isinstance(experiments, list), "experiments", "must be a list"):
        keys = [e.get("key") for e in experiments if isinstance(e, dict)]
        need(len(keys) == len(set(keys)), "experiments", "keys must be unique")
        for i, exp in enumerate(experiments):
            where = f"experiments[{i}]"
            if not need(isinstance(exp, dict), where, "must be an object"):
                continue
            where = f"experiments[{exp.get('key', i)}]"
            for key in ("key", "title", "paper_section"):
                need(isinstance(exp.get(key), str) and exp.get(key), f"{where}.{key}", "must be a non-empty string")
            need(isinstance(exp.get("seeds"), list) and all(isinstance(s, int) for s in exp["seeds"]),
                 f"{where}.seeds", "must be a list of integers")
            for key in ("plots", "notes"):
                need(isinstance(exp.get(key), list) and all(isinstance(p, str) for p in exp[key]),
                     f"{where}.{key}", "must be a list of strings")
            need(exp.get("wall_s") is None or _number(exp["wall_s"]), f"{where}.wall_s", "must be a number or null")
            for key in ("basis", "over"):  # optional (older documents lack them)
                need(isinstance(exp.get(key, ""), str), f"{where}.{key}", "must be a string")
            figures = exp.get("figures")
            if not need(isinstance(figures, list) and bool(figures), f"{where}.figures", "must be a non-empty list"):
                continue
            for j, fig in enumerate(figures):
                at = f"{where}.figures[{j}]"
                if not need(isinstance(fig, dict), at, "must be an object"):
                    continue
                need(isinstance(fig.get("name"), str) and fig["name"], f"{at}.name", "must be a non-empty string")
                need(isinstance(fig.get("unit"), str) and fig["unit"], f"{at}.unit", "must be a non-empty string")
                need(isinstance(fig.get("method"), str) and fig["method"], f"{at}.method", "must be a non-empty string")
                need(fig.get("value") is None or _number(fig["value"]), f"{at}.value", "must be a number or null")
                need(fig.get("value") is not None or bool(fig.get("note")), f"{at}.note",
                     "must say why when value is null")
                need(isinstance(fig.get("seeds"), list) and all(isinstance(s, int) for s in fig["seeds"]),
                     f"{at}.seeds", "must be a list of integers")
                for key in ("spread", "paper"):
                    need(fig.get(key) is None or _number(fig[key]), f"{at}.{key}", "must be a number or null")
                need(isinstance(fig.get("headline"), bool), f"{at}.headline", "must be true or false")
                need(fig.get("better", "") in BETTER, f"{at}.better", f"must be one of {BETTER}")
                for key in ("paper_basis", "over", "was"):  # optional (older documents lack them)
                    need(isinstance(fig.get(key, ""), str), f"{at}.{key}", "must be a string")
                need(fig.get("n") is None or (isinstance(fig["n"], int) and fig["n"] >= 0), f"{at}.n",
                     "must be a count or null")
    if problems:
        raise SchemaError("; ".join(problems))


STRUCK = ("table", "platform")  # what the arm must never hit (issue 11); the rest: a distractor, itself


def collisions_with(collisions: Iterable[dict[str, Any]] | None, struck: tuple[str, ...] = STRUCK) -> int:
    """How many of a trial's recorded arm collisions (rig truth, ``Rig.collisions()``) hit one of ``struck``."""
    return sum(1 for c in collisions or () if c.get("other") in struck)
