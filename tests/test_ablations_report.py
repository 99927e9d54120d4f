"""docs/benchmark.md's inference ablations (model/reports/ablations.py): each row's figures from its run, the block
placed before the sample-efficiency section and carried when `aden report` rewrites the page."""

from __future__ import annotations

import json

import pytest

from model.evaluation.sections import ABLATIONS, carry_sections, extract_section
from model.reports import ablations

PAGE = "# Benchmark\n\n## Methods compared\n\ntable\n\n## Sample efficiency\n\ncurve\n"


def _run(well_posed: float, symmetric: float, name: str) -> dict:
    table = {"2": {"sets": 4, "rot_acc@15": well_posed, "sym_rot_acc@15": well_posed}}
    sym = {"2": {"sets": 2, "rot_acc@15": 10.0, "sym_rot_acc@15": symmetric}}
    meta = {"split": "test", "max_sequences": 3, "orders": 2, "boxes": "mask", "hardware": "AMD EPYC (2 cores)"}
    return {
        "symmetry": {"seen": {"well-posed": table, "symmetric": sym}, "unseen": {"well-posed": table}},
        "rank_ms_per_set": 12.5,
        "meta": {**meta, "command": f"aden evaluate --out {name}.json"},
    }


def test_each_row_reads_its_run_and_the_block_sits_before_the_sample_efficiency(tmp_path):
    for name, well_posed in (("shipped", 42.0), ("discriminator", 30.5), ("m50", 38.25)):
        (tmp_path / f"{name}.json").write_text(json.dumps(_run(well_posed, 80.0, name)))
    page = tmp_path / "benchmark.md"
    page.write_text(PAGE)
    assert ablations.main(["--runs", str(tmp_path), "--page", str(page)]) == 0
    text = page.read_text()
    assert text.index(ablations.HEADING) < text.index("## Sample efficiency")
    assert "| as served: MM at the discriminator's top 50 of M = 500 | 42.0 | 42.0 | 80.0 | - | 12.5 |" in text
    assert "| the discriminator's argmax (the paper's ranking) | 30.5 | 30.5 | 80.0 | - | 12.5 |" in text
    assert "| M = 50, MM at all 50 | 38.2 | 38.2 |" in text
    assert "KDE" not in text.split("Commands:")[0].split("|---|")[1]  # no run, no row
    assert "`--boxes mask`" in text
    rewritten = carry_sections(text, PAGE)  # aden report writes the page anew: the block comes along
    assert extract_section(rewritten, ABLATIONS) == extract_section(text, ABLATIONS)
    assert rewritten.index(ablations.HEADING) < rewritten.index("## Sample efficiency")


def test_without_the_served_row_nothing_is_written(tmp_path):
    (tmp_path / "kde.json").write_text(json.dumps(_run(40.0, 70.0, "kde")))
    page = tmp_path / "benchmark.md"
    page.write_text(PAGE)
    with pytest.raises(SystemExit, match="shipped.json"):
        ablations.main(["--runs", str(tmp_path), "--page", str(page)])
    assert page.read_text() == PAGE
