"""bench.reaching's summary from hand-made reaches (no rig): the paper's Table 1 in mm by its own
15 px ≈ 10 mm, labelled as converted; millimetres first, this rig's px after; the seeds counted."""

from __future__ import annotations

import json

import pytest

from bench import report
from bench.reaching import PAPER_TABLE_1, REGIONS, summarize
from bench.results import document, paper_mm_basis, paper_px_to_mm, validate


@pytest.mark.parametrize(("px", "mm"), [(21.7, 14.5), (16.3, 10.9), (12.6, 8.4), (11.7, 7.8), (15.0, 10.0)])
def test_the_papers_pixels_in_millimetres_by_its_own_scale(px, mm):
    assert paper_px_to_mm(px) == mm
    assert "converted" in paper_mm_basis(px) and f"{px:g} px" in paper_mm_basis(px)


def _raw() -> dict:
    sizes, seeds = [8, 22, 63, 143], [0, 1, 2]
    trials = [{"seed": seed, "method": "network", "size": size, "region": region, "ok": True, "reason": "",
               "px_vision": 2.0, "px_true": 3.0 + seed, "mm": 3.0 * (3.0 + seed), "collisions": []}
              for seed in seeds for size in sizes for region in REGIONS]
    return {"seeds": seeds, "sizes": sizes, "regions": list(REGIONS), "trials": trials, "unmeasurable": {},
            "paper_table_1_px": {str(n): {**dict(zip(REGIONS, row[:7])), "mean": row[7]}
                                 for n, row in PAPER_TABLE_1.items()}}


def test_the_mm_rows_carry_the_papers_table_converted_and_come_first(tmp_path):
    exp = summarize(_raw(), tmp_path)
    validate(json.loads(json.dumps(document([exp], False, "t", 2))))
    mm = {f.name: f for f in exp.figures if f.unit == "mm" and f.method == "novice" and "mean of regions" in f.name}
    assert {name: f.paper for name, f in mm.items()} == {
        "first reach, 8 samples, mean of regions": 14.5, "first reach, 22 samples, mean of regions": 10.9,
        "first reach, 63 samples, mean of regions": 8.4, "first reach, 143 samples, mean of regions": 7.8}
    assert all(f.headline and "converted" in f.paper_basis for f in mm.values())
    sixty_three = mm["first reach, 63 samples, mean of regions"]
    assert sixty_three.value == pytest.approx(12.0) and sixty_three.seeds == [0, 1, 2] and sixty_three.n == 3
    names = [(f.name, f.unit) for f in exp.figures]
    assert names.index(("first reach, 63 samples, mean of regions", "mm")) < names.index(
        ("first reach, 63 samples, mean of regions (true image points)", "px"))
    assert exp.basis.startswith("3 seeds (0, 1, 2) × 7 placements")
    head = "\n".join(report.headline([exp]))
    assert ("| first reach, 63 samples, mean of regions | mm | 3 seeds (0, 1, 2) × 7 placements | 12 ± 3 | "
            "8.4 (converted: the paper's 12.6 px at its 15 px ≈ 10 mm) |") in head
    assert ("| first reach, 63 samples, mean of regions (true image points) | this rig's px | 3 seeds (0, 1, 2) × 7 "
            "placements | 4 ± 1 | 12.6 (the paper's px) |") in head
    rows = [line.split(" | ")[1] for line in head.splitlines()[2:]]
    assert rows.index("this rig's px") > max(i for i, unit in enumerate(rows) if unit == "mm")  # mm first
    assert any("3.0 mm of rig-truth error per true px" in note for note in exp.notes)
