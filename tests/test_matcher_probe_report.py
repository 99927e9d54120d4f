"""model/reports/matcher_probe.py: a matcher's features are kept only above ImageNet's on the same crops."""

from __future__ import annotations

import json

from model.reports import matcher_probe


def _report():
    return matcher_probe


def _probe_record(spatial15: float) -> dict:
    arm = {"probe, pooled": {"15": 1.0, "30": 2.0}, "probe, spatial": {"15": spatial15, "30": 50.0}}
    summary = {"well-posed": {"pairs": 100, **arm}, "symmetric": {"pairs": 10, **arm}}
    return {"meta": {"command": "probe", "machine": "test", "train_sequences": 5}, "summary": summary}


def test_features_are_judged_against_imagenet_on_their_own_crops(tmp_path):
    report = _report()
    for name, score in (
        ("observability_probe_full_test.json", 17.2),
        ("observability_probe_xfeat.json", 30.4),
        ("observability_probe_subset20_imagenet.json", 12.0),
        ("observability_probe_subset20_disk.json", 11.0),
    ):
        (tmp_path / name).write_text(json.dumps(_probe_record(score)))
    text = report.section(report.rows(tmp_path))
    assert "30.4 % against ImageNet's 17.2 %, beats it: keep." in text
    # DISK is judged against ImageNet on its own subset (12.0), not against the whole split's 17.2.
    assert "DISK 128-d dense map, pooled to 5x5 11.0 % against ImageNet's 12.0 %, does not beat it: not kept." in text
    assert text.count("| first 20 sequences a category |") == 2
