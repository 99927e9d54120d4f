"""model/reports/e2e_test.py: issue 29's goals judged on pooled, N-averaged test figures."""

from __future__ import annotations

import json

from model.reports import e2e_test


def _rows(acc: float, sets: int, prior: float = 0.0) -> dict:
    row = {"rot_acc@15": acc, "sym_rot_acc@15": acc, "prior_sym_rot_acc@15": prior, "sets": sets}
    return {str(n): dict(row) for n in range(2, 9)}


def _results(split: str, seen: float, unseen: float, steps: str, symmetric: tuple[float, float] = (80.0, 90.0)):
    sym, prior = symmetric
    return {
        "symmetry": {
            "seen": {"well-posed": _rows(seen, 30), "symmetric": _rows(sym, 10, prior)},
            "unseen": {"well-posed": _rows(unseen, 10), "symmetric": _rows(sym, 10, prior)},
        },
        "meta": {"command": f"aden evaluate --split {split}", "trained": {"train_steps": steps}},
    }


def test_pooling_weighs_each_category_group_by_its_sets():
    report = e2e_test
    seen, unseen = _rows(40.0, 30), _rows(20.0, 10)
    assert report.pooled_over_n([seen, unseen]) == 35.0  # (40 * 30 + 20 * 10) / 40, the same at every N
    unseen["2"]["sets"] = 0  # a set-less N counts only the group that has sets there
    assert abs(report.pooled_over_n([seen, unseen]) - (40.0 + 6 * 35.0) / 7) < 1e-9


def test_goals_are_judged_for_aden_against_the_warm_start(tmp_path):
    report = e2e_test
    files = {
        "warmup-test.json": _results("test", 37.0, 29.0, "7955"),
        "warmup-test_seen.json": _results("test_seen", 42.0, 42.0, "7955"),
        "aden-test.json": _results("test", 40.0, 20.0, "3000", symmetric=(95.0, 90.0)),
        "aden-test_seen.json": _results("test_seen", 44.0, 44.0, "3000"),
    }
    for name, results in files.items():
        (tmp_path / name).write_text(json.dumps(results))
    text = report.section(tmp_path)
    assert "held-out objects, well-posed, at least 30 %: 35.0 % against 30 %: met" in text
    assert "at least 45 %: 44.0 % against 45 %: not met" in text
    assert "regression's on held-out objects: 35.0 against 35.0 %: met" in text  # 37 * 3/4 + 29 / 4 = 35
    assert "regression's on new sequences: 44.0 against 42.0 %: met" in text
    assert "held-out objects: symmetry-aware top-1 at least the identity prior's: 95.0 against 90.0 %: met" in text
    assert "new sequences: symmetry-aware top-1 at least the identity prior's: 80.0 against 90.0 %: not met" in text
    assert "| step 3000 |" in text
    assert text.count("aden evaluate --split") == 4
    assert "ranked by MM" not in text  # no such evaluation: no row, no goals
    (tmp_path / "aden-mm-test.json").write_text(json.dumps(_results("test", 50.0, 30.0, "3000")))
    text = report.section(tmp_path)
    assert "for ADen (M = 500, ranked by MM: the discriminator's softmax spread over its own samples):" in text
    assert "45.0 against 35.0 %: met" in text  # MM's own goals: 50 * 3/4 + 30 / 4 = 45, held-out only


def test_the_ranking_section_adds_the_candidates_study_beside_the_evaluations(tmp_path):
    report = e2e_test
    evaluation = _results("val", 40.0, 40.0, "4260")
    for group in evaluation["symmetry"].values():
        for rows in group.values():
            for row in rows.values():
                row.update({"top5_acc@15": 60.0, "best_of_m_acc@15": 99.0})
    evaluation["meta"].update(ranking="mm", hypotheses="generator")
    (tmp_path / "val-mm.json").write_text(json.dumps(evaluation))
    study = {
        "rankings": {
            "mm": {"acc15": 50.4, "agrees_with_mm": 100.0, "images": 3136, "median_ms_per_batch": 802.6},
            "mm candidates 50": {"acc15": 50.4, "agrees_with_mm": 96.7, "images": 3136, "median_ms_per_batch": 19.4},
        },
        "meta": {"command": "python experiments/mm_candidates_study.py", "threads": 1, "hardware": "2 cores"},
    }
    (tmp_path / "mm-candidates.json").write_text(json.dumps(study))
    text = report.ranking_section(tmp_path)
    assert "| mm | generator | step 4260 | 40.0 |" in text
    assert "| mm candidates 50 | 50.4 | 96.7 | 19.4 |" in text
    assert "3136 images; 1 thread(s)" in text
    assert "Command: `python experiments/mm_candidates_study.py` (2 cores)" in text
    assert "MM's weights and widths" not in text  # no such study yet
    weights = {
        "rankings": {
            "tau 1 scale 1": {"acc15": 60.6, "agrees_with_mm": 100.0, "images": 3136},
            "tau 2 scale 0.5": {"acc15": 61.0, "agrees_with_mm": 80.5, "images": 3136},
        },
        "meta": {
            "command": "python experiments/mm_weights_study.py",
            "checkpoint": "c",
            "candidates": 50,
            "hardware": "h",
        },
    }
    (tmp_path / "mm-weights.json").write_text(json.dumps(weights))
    text = report.ranking_section(tmp_path)
    assert "| tau 2 scale 0.5 | 61.0 | 80.5 |" in text
    assert "MM at the discriminator's top 50" in text


def test_the_shipped_models_confidence_is_tabulated_from_its_calibration_records(tmp_path):
    report = e2e_test
    shipped = _results("test", 40.0, 30.0, "5051")
    bins = [
        {"lower": k / 15, "upper": (k + 1) / 15, "count": 0, "confidence": None, "accuracy": None} for k in range(15)
    ]
    bins[0].update(count=30, accuracy=0.1)
    bins[2].update(count=10, accuracy=0.3)
    bins[14].update(count=20, accuracy=0.95)
    top1 = {"ece": 0.0421, "mean_confidence": 0.586, "accuracy": 0.592, "bins": bins}
    shipped["calibration"] = {
        "raw": {"temperature": 1.0, "images": 3136, "top1": {**top1, "ece": 0.2}},
        "calibrated": {"temperature": 3.2386, "images": 3136, "top1": top1},
    }
    (tmp_path / "shipped-test.json").write_text(json.dumps(shipped))
    text = report.section(tmp_path)
    assert "| test (calibrated) | 3.24 | 0.042 | 0.586 | 0.592 | 0.150 (40) | 0.950 (20) | 3136 |" in text
    assert "| test (raw) | 1 | 0.200 |" in text
    assert "for the shipped model" in text


def test_the_larger_symmetric_sample_is_judged_against_the_prior_on_its_own(tmp_path):
    report = e2e_test
    assert report.symmetric_sample_lines(tmp_path) == []  # not evaluated: nothing said
    files = {
        "shipped-symmetric-test.json": _results("test", 0.0, 0.0, "5051", symmetric=(88.0, 86.0)),
        "shipped-symmetric-test_seen.json": _results("test_seen", 0.0, 0.0, "5051", symmetric=(70.0, 75.0)),
    }
    for name, results in files.items():
        (tmp_path / name).write_text(json.dumps(results))
    text = "\n".join(report.symmetric_sample_lines(tmp_path))
    assert "| the shipped model | held-out objects | 20 | 88.0 | 86.0 | met |" in text  # 10 sets seen + 10 unseen
    assert "| the shipped model | new sequences | 20 | 70.0 | 75.0 | not met |" in text
    assert "warm start" not in text
    shipped = {**_results("test", 40.0, 40.0, "5051", symmetric=(80.0, 90.0)), "calibration": {}}
    (tmp_path / "shipped-test.json").write_text(json.dumps(shipped))
    section = report.section(tmp_path)  # the larger sample decides the goal, not the few sequences of the 8 a category
    assert (
        "held-out objects (the larger sample below): symmetry-aware top-1 at least the identity prior's: 88.0"
        in section
    )
