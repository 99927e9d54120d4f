"""docs/capture.md: streamed dense walk-arounds (issue 30), from `aden evaluate-capture`'s JSON.

    python -m model.reports.capture --run runs/capture/test.json --fit-run runs/capture/val.json \
        --ablation "contrast 0.01=runs/capture/test-c0.01.json" --out docs/capture.md
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from model.evaluation.comparison import box_note

GOAL_ACC15 = 0.90  # all pairs of frames after the last frame, mean over the walk-arounds
GOAL_AUROC = 0.80  # the confidence (mass_within_15deg) for "top-1 within 15 degrees"


def _pct(value: float) -> str:
    return f"{100 * value:.1f} %"


def summary_rows(label: str, document: dict) -> list[str]:
    s = document["summary"]
    return [
        f"| {label} | {s['sequences']} | {_pct(s['acc15_all_pairs_mean'])} | {_pct(s['frames_reached'])} | "
        f"{_pct(s['frame_top1_within_15'])} | {s['confidence_auroc']:.3f} | {s['update_ms_median']:.0f} / "
        f"{s['update_ms_p90']:.0f} |"
    ]


SUMMARY_HEADER = [
    "| run | walk-arounds | Acc@15, all pairs of frames (mean) | frames reached | frames' top-1 within 15 deg | "
    "confidence AUROC | matching + averaging a frame, median / p90 (ms) |",
    "|---|---|---|---|---|---|---|",
]


def failures(run: dict) -> list[str]:
    """The walk-arounds below the bar, by how they fail: the matches do not reach some frames (the chain broke and
    no loop closure rejoined it), or they reach every frame and some rotations are wrong (wrong pairs accepted)."""
    below = [r for r in run["sequences"] if r["acc15_all_pairs"] < GOAL_ACC15]
    if not below:
        return []
    broken = [r for r in below if r["reached"] < r["frames"]]
    wrong = [r for r in below if r["reached"] == r["frames"]]

    def names(rows: list[dict]) -> str:
        return ", ".join(f"{r['sequence']} ({_pct(r['acc15_all_pairs'])})" for r in rows) or "none"

    return [
        "## What fails",
        "",
        f"{len(below)} of {len(run['sequences'])} walk-arounds are below {_pct(GOAL_ACC15)} on their own.",
        "",
        f"- The chain breaks, and the frames after the break keep ADen's answer: {names(broken)}.",
        f"- Every frame reached, some rotations wrong (weak pairs accepted where nothing contradicts them): "
        f"{names(wrong)}.",
        "",
    ]


def boxes_line(runs: list[dict]) -> str:
    """What the model's crops were drawn around: model/multiview/capture_eval.py records no box mode, its sets are
    CO3DDataset's default crops (the mask box); a --no-model run crops nothing."""
    cropped = [r for r in runs if not r["meta"]["model"].startswith("none")]
    return (f"{box_note(cropped)} " if cropped else "") + "The matches read the whole frames."


def render(run: dict, fit_run: dict | None, ablations: list[tuple[str, dict]]) -> str:
    meta, s = run["meta"], run["summary"]
    acc_ok, auroc_ok = s["acc15_all_pairs_mean"] >= GOAL_ACC15, s["confidence_auroc"] >= GOAL_AUROC
    lines = [
        "# Capture sessions: dense walk-arounds streamed frame by frame",
        "",
        "Written by `model/reports/capture.py` from `aden evaluate-capture` runs; do not edit by hand. Each "
        "sequence of a dense render (held-out objects on a floor inside a papered room, 36 frames of 320x240 "
        "about 10 degrees apart; `aden render DIR --procedural 0 --splits test --sequences-per-object 1 --frames 36 "
        "--size 320 --scene-shares 1 0 0`) is fed to model/multiview's CaptureSession one frame at a time with the "
        "render's intrinsics, as gRPC StreamPoses does: SIFT on the frame, matched with the last frames and a few "
        "keyframes (loop closure), poselib's relative poses, the rotations averaged over the trusted pairs. After "
        "the last frame each frame's answer is the served one (model/multiview/frame_answers.py): the averaged "
        "rotation among ADen's hypotheses for [frame 0, frame] where the matches reach the frame, ADen's alone "
        "elsewhere. Acc@15 counts every pair of frames (the relative rotation from their top-1 rotations); the "
        "confidence is each frame's mass_within_15deg. The times here are the offline loop's (features, matching "
        "and averaging, no decode and no model); the served per-frame update is in docs/performance.md.",
        "",
        f"Main run: `{meta['command']}`, {meta['date']}, {meta['hardware']}; model {meta['model']}; features "
        f"{json.dumps(meta['features'])}; support probability {json.dumps(meta['support'])}.",
        "",
        boxes_line([run, *(document for _, document in ablations)]),
        "",
        "## The bars (issue 30)",
        "",
        f"- After the last frame, Acc@15 over all pairs of frames at least {_pct(GOAL_ACC15)}: "
        f"{_pct(s['acc15_all_pairs_mean'])}, **{'met' if acc_ok else 'not met'}**.",
        f"- The confidence's AUROC at least {GOAL_AUROC}: {s['confidence_auroc']:.3f}, "
        f"**{'met' if auroc_ok else 'not met'}**.",
        "",
        *SUMMARY_HEADER,
        *summary_rows("main", run),
        *[row for label, document in ablations for row in summary_rows(label, document)],
        "",
    ]
    if ablations:
        lines += ["Other runs, one change each against the main run:", ""]
        lines += [f"- {label}: `{document['meta']['command']}`" for label, document in ablations]
        lines.append("")
    if fit_run is not None and "support_fit" in fit_run:
        fit = fit_run["support_fit"]
        lines += [
            "## The support probability",
            "",
            "The averaged rotation's probability is logistic in log(1 + the inliers of its agreeing pairs) and "
            "their count, fit on the validation split's walk-arounds with the two slopes L2-penalised "
            "(model/multiview/capture_eval.py's SUPPORT_RIDGE: a split with few wrong frames is nearly separable) "
            f"(`{fit_run['meta']['command']}`, {fit_run['summary']['sequences']} walk-arounds): bias "
            f"{fit['bias']:.3f}, {fit['per_log_inliers']:.3f} per log inlier, {fit['per_pair']:.3f} per pair. "
            "The main run above scores the test split with those constants.",
            "",
        ]
    lines += failures(run)
    lines += [
        "## Every walk-around",
        "",
        "| sequence | category | frames reached | Acc@15, all pairs | matching + averaging, median (ms) |",
        "|---|---|---|---|---|",
    ]
    for r in sorted(run["sequences"], key=lambda r: r["acc15_all_pairs"]):
        update = sorted(r["update_s"])[len(r["update_s"]) // 2]
        lines.append(
            f"| {r['sequence']} | {r['category']} | {r['reached']} / {r['frames']} | "
            f"{_pct(r['acc15_all_pairs'])} | {1000 * update:.0f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, required=True, help="the main `aden evaluate-capture` JSON")
    parser.add_argument("--fit-run", type=Path, default=None, help="the --fit run the support constants came from")
    parser.add_argument("--ablation", nargs="*", default=[], metavar="LABEL=FILE")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    ablations = []
    for item in args.ablation:
        label, _, path = item.partition("=")
        ablations.append((label, json.loads(Path(path).read_text())))
    fit_run = json.loads(args.fit_run.read_text()) if args.fit_run else None
    text = render(json.loads(args.run.read_text()), fit_run, ablations)
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
