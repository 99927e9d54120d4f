"""model/reports/model_swap.py: the shipped model's served forward against the previous one's, by round."""

from __future__ import annotations

import json

import pytest

from model.reports import model_swap


def _run(path, median_ms: float, ranking: str | None = None) -> None:
    reference = {"forward": {"median_ms": median_ms}, "runtime": "onnxruntime", "checkpoint": str(path)}
    if ranking is not None:
        reference.update(ranking=ranking, candidates=50)
    path.write_text(json.dumps({"service_reference": reference}))


def test_the_ratio_is_the_median_of_each_rounds_ratio(tmp_path):
    report = model_swap
    for k, (previous, shipped) in enumerate([(50.0, 60.0), (80.0, 80.0), (50.0, 75.0)], 1):
        _run(tmp_path / f"previous-{k}.json", previous)
        _run(tmp_path / f"shipped-{k}.json", shipped, "mm")
    _run(tmp_path / "previous-4.json", 10.0)  # a round without its second half is left out
    markdown = tmp_path / "learning.md"
    markdown.write_text("# Learning\n")
    assert report.main(["--runs", str(tmp_path), "--markdown", str(markdown)]) == 0
    text = markdown.read_text()
    assert "| 1 | 50.0 | 60.0 | 1.20 | mm at 50 candidates | onnxruntime |" in text
    assert "| 4 |" not in text
    assert "Median ratio 1.20" in text  # of 1.2, 1.0, 1.5
    assert ": met;" in text
    assert "served forward 75.0 ms" in text


def test_no_complete_round_is_refused(tmp_path):
    report = model_swap
    _run(tmp_path / "previous-1.json", 50.0)
    with pytest.raises(SystemExit, match="no complete round"):
        report.main(["--runs", str(tmp_path), "--markdown", str(tmp_path / "x.md")])
