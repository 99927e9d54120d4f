"""model/reports/capture.py: docs/capture.md's verdicts come from the run's figures."""

from __future__ import annotations

from model.multiview import capture_eval
from model.reports import capture


def _report():
    return capture


def _run(acc: float, auroc: float) -> dict:
    summary = {
        "sequences": 2,
        "acc15_all_pairs_mean": acc,
        "frames_reached": 0.9,
        "frame_top1_within_15": 0.8,
        "confidence_auroc": auroc,
        "update_ms_median": 100.0,
        "update_ms_p90": 200.0,
    }
    meta = {"command": "capture_eval d", "date": "today", "hardware": "2 cores", "model": "m", "features": {}}
    sequence = {"sequence": "book_0", "category": "book", "reached": 5, "frames": 36, "acc15_all_pairs": 0.079}
    return {"meta": meta | {"support": {}}, "summary": summary, "sequences": [sequence | {"update_s": [0.1, 0.2]}]}


def test_the_bars_are_judged_from_the_run():
    report = _report()
    text = report.render(_run(0.95, 0.85), None, [])
    assert "Acc@15 over all pairs of frames at least 90.0 %: 95.0 %, **met**" in text
    assert "0.850, **met**" in text
    assert "| book_0 | book | 5 / 36 | 7.9 % | 200 |" in text
    assert "- The chain breaks, and the frames after the break keep ADen's answer: book_0 (7.9 %)." in text
    assert "some rotations wrong (weak pairs accepted where nothing contradicts them): none." in text
    text = report.render(_run(0.899, 0.79), None, [("contrast 0.01", _run(0.5, 0.5))])
    assert "89.9 %, **not met**" in text
    assert "0.790, **not met**" in text
    assert "| contrast 0.01 | 2 | 50.0 % |" in text


def test_the_page_says_the_models_crops_are_at_the_mask_box():
    from model.evaluation.comparison import BOX_NOTES

    report = _report()
    # aden evaluate-capture records no box mode: its crops are the dataset's, at the mask box.
    assert f"\n\n{BOX_NOTES['mask']} The matches read the whole frames.\n\n## The bars" in report.render(
        _run(0.95, 0.85), None, []
    )
    untrained = _run(0.9, 0.8)
    untrained["meta"]["model"] = "none (the identity where the matches do not reach)"
    assert report.boxes_line([untrained]) == "The matches read the whole frames."  # no model, no crop


def test_the_support_fit_stays_finite_and_rises_with_inliers_on_a_separable_split():
    from model.multiview.support import FrameSupport

    # Frames backed by many inliers are right, those backed by few wrong: unpenalised, the slopes would diverge.
    inliers = [20, 30, 40, 50, 400, 600, 800, 1000]
    run = {
        "frames": 9,
        "reached_mask": [True] * 9,
        "support_pairs": [0] + [2] * 8,
        "support_inliers": [0, *inliers],
        "averaged_error_deg": [0.0] + [40.0] * 4 + [2.0] * 4,
    }
    fitted = capture_eval.fit_support([run])
    assert 0 < fitted.per_log_inliers < 5, fitted  # unpenalised: 10.2, and the pair slope -20
    few, many = (fitted.probability(FrameSupport(inliers=n, pairs=2)) for n in (30, 800))
    assert few < 0.5 < many


def test_aden_evaluate_capture_takes_the_make_targets_arguments():
    from model.cli import COMMANDS, build_parser

    argv = ["evaluate-capture", "walk-dense-val", "--split", "val", "--fit", "--out", "runs/capture/val.json"]
    args = build_parser(argv).parse_args(argv)
    assert COMMANDS[args.command][0] == capture_eval.__name__
    chosen = (str(args.data), args.split, args.fit, str(args.out))
    assert chosen == ("walk-dense-val", "val", True, "runs/capture/val.json")
