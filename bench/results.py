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
           "note": "", "headline": true}]}]}

A figure's ``method`` is ``novice`` (ours) or the peer that produced it (``calibrated``,
``broyden``, ``linear``, ...); ``value`` is null when nothing could be measured (``note``
says why); ``spread`` is the standard deviation over seeds (null with one seed); ``n`` how
many measurements the value summarises; ``paper`` the paper's figure for the same quantity;
``headline`` puts it in the report's headline table.
Plots and sources are file names relative to the results file.
"""

from __future__ import annotations

import math
import platform
import statistics
from dataclasses import asdict, dataclass, field
from typing import Any, Iterable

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

    def add(self, name: str, values: Iterable[float | None], unit: str, seeds: list[int] | None = None,
            method: str = "novice", paper: float | None = None, note: str = "",
            headline: bool = False) -> Figure:
        """A figure from measurements: their mean, their spread over seeds, how many."""
        measured = [float(v) for v in values if v is not None and math.isfinite(float(v))]
        figure = Figure(name=name, value=statistics.fmean(measured) if measured else None, unit=unit,
                        seeds=list(self.seeds if seeds is None else seeds), method=method, n=len(measured),
                        spread=statistics.stdev(measured) if len(measured) > 1 else None, paper=paper,
                        note=note or ("" if measured else "nothing measurable"), headline=headline)
        self.figures.append(figure)
        return figure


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
            figures = exp.get("figures")
            if not need(isinstance(figures, list) and figures, f"{where}.figures", "must be a non-empty list"):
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
                need(fig.get("n") is None or (isinstance(fig["n"], int) and fig["n"] >= 0), f"{at}.n",
                     "must be a count or null")
    if problems:
        raise SchemaError("; ".join(problems))
