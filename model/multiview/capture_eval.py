"""`aden evaluate-capture` (issue 30): dense walk-arounds streamed frame by frame through a capture session.

Each sequence of a dense render (`aden render DIR --procedural 0 --splits test --sequences-per-object 1 --frames 36
--size 320 --scene-shares 1 0 0`: held-out objects on a floor inside a papered room, frames ~10 degrees apart) is
fed to model/multiview's CaptureSession one frame at a time, with the render's intrinsics, and with the model's
answer for the set [frame 0, frame i] (all M hypotheses) as a served session has it. After the last frame:
- Acc@15 over all pairs of frames (the relative rotation of every pair from the frames' top-1 rotations);
- the confidence's AUROC (each frame's mass_within_15deg, for "its top-1 within 15 degrees of the truth");
- the per-frame update (features + matching + averaging, without the model's forward), median and p90.
--fit refits the averaged rotation's support probability (model/multiview/frame_answers.py) on the frames and
prints its coefficients. Writes a JSON with every sequence's figures (--out), which `python -m model.reports.capture`
turns into docs/capture.md.
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from PIL import Image

from model.calibration import auroc
from model.checkpoint import SHIPPED_CHECKPOINT
from model.data.co3d import CO3DDataset
from model.data.co3d_format import list_categories
from model.hardware import describe_hardware
from model.multiview.capture_session import CaptureSession
from model.multiview.frame_answers import SupportModel, session_answers
from model.multiview.so3 import angle_deg
from model.postprocess import reference_poses
from model.two_view.features import sift_features
from model.two_view.settings import (
    SESSION_CONTRAST_THRESHOLD,
    SESSION_FEATURE_MAX_SIDE,
    SESSION_MAX_FEATURES,
)


def all_pairs_accuracy(predicted: np.ndarray, truth: np.ndarray, degrees: float = 15.0) -> float:
    i, j = np.triu_indices(len(truth), k=1)
    relative_p = predicted[j] @ predicted[i].transpose(0, 2, 1)
    relative_t = truth[j] @ truth[i].transpose(0, 2, 1)
    return float((angle_deg(relative_p, relative_t) < degrees).mean())


def model_answers(predictor, whole: dict, frames: int) -> list:
    """The model's full-M answer for each set [frame 0, frame i]."""
    if predictor is None:
        return [None] * frames
    m = predictor.config.num_hypotheses
    crops, params = whole["images"], whole["crop_params"]
    sets = [(crops[[0, i]], params[[0, i]]) for i in range(1, frames)]
    answers = [None]
    for start in range(0, len(sets), 8):
        for result in predictor.predict_prepared(sets[start : start + 8], top_k=m):
            answers.append(result[1])
    return answers


def stream_sequence(root: Path, whole: dict, predictor, args) -> dict:
    frames = len(whole["image_paths"])
    session = CaptureSession()
    update_s = []
    for f in range(frames):
        with Image.open(root / whole["image_paths"][f]) as image:
            pixels = np.asarray(image.convert("RGB"))
        started = time.perf_counter()
        features = sift_features(
            pixels,
            whole["intrinsics"][f].double().numpy(),
            max_side=args.max_side,
            max_features=args.max_features,
            contrast_threshold=args.contrast,
        )
        session.add(features)
        update_s.append(time.perf_counter() - started)
    graph = session.graph
    truth = whole["rotations"].double().numpy()
    truth = truth @ truth[0].T  # relative to frame 0 (already, up to roundoff)
    adan = model_answers(predictor, whole, frames)
    if predictor is None:  # the identity for the frames the matches do not reach
        adan = [reference_poses()] * frames
    answers = session_answers(adan, graph.rotations, graph.reached, graph.support, top_k=1)
    top1 = np.stack([a.poses.rotations[0].double().numpy() for a in answers])
    errors = angle_deg(top1, truth)
    return {
        "sequence": whole["sequence"],
        "category": whole["category"],
        "frames": frames,
        "reached": int(graph.reached.sum()),
        "acc15_all_pairs": all_pairs_accuracy(top1, truth),
        "frame_error_deg": errors.tolist(),
        "confidence": [a.poses.mass_within_15deg for a in answers],
        "support_pairs": [s.pairs for s in graph.support],
        "support_inliers": [s.inliers for s in graph.support],
        "averaged_error_deg": angle_deg(graph.rotations, truth).tolist(),
        "reached_mask": graph.reached.tolist(),
        "update_s": update_s,
    }


SUPPORT_RIDGE = 1.0  # the L2 penalty on the two slopes: on a split with few wrong frames the data is nearly
# separable, and unpenalised Newton steps run the slopes off to extremes that say nothing about a new object


def fit_support(results: list[dict], ridge: float = SUPPORT_RIDGE) -> SupportModel:
    """Logistic regression (Newton steps, L2-penalised slopes) of "averaged rotation within 15 degrees" on the
    support of the frames after the first that the matches reach."""
    x, y = [], []
    for r in results:
        for f in range(1, r["frames"]):
            if r["reached_mask"][f] and r["support_pairs"][f] > 0:
                x.append([1.0, np.log1p(r["support_inliers"][f]), r["support_pairs"][f]])
                y.append(r["averaged_error_deg"][f] < 15.0)
    x, y = np.array(x), np.array(y, dtype=float)
    penalty = np.diag([1e-6, ridge, ridge])
    w = np.zeros(3)
    for _ in range(50):
        p = 1.0 / (1.0 + np.exp(-x @ w))
        hessian = x.T @ (x * (p * (1 - p))[:, None]) + penalty
        w -= np.linalg.solve(hessian, x.T @ (p - y) + penalty @ w)
    return SupportModel(*map(float, w))


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("data", type=Path, help="a dense render (see the module's docstring)")
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--no-model", action="store_true", help="unreached frames answer the identity")
    parser.add_argument("--max-side", type=int, default=SESSION_FEATURE_MAX_SIDE)
    parser.add_argument("--max-features", type=int, default=SESSION_MAX_FEATURES)
    parser.add_argument("--contrast", type=float, default=SESSION_CONTRAST_THRESHOLD)
    parser.add_argument("--split", default="test", help="the render's split (a dense render of val: --splits val)")
    parser.add_argument("--sequences", nargs="*", help="only these sequences")
    parser.add_argument("--fit", action="store_true", help="refit the support probability and print it")
    parser.add_argument("--out", type=Path)


def run(args: argparse.Namespace) -> int:
    predictor = None
    if not args.no_model:
        from model.inference import PosePredictor

        predictor = PosePredictor.from_checkpoint(args.checkpoint)
    image_size = predictor.config.image_size if predictor is not None else 224
    results = []
    for category in list_categories(args.data):
        dataset = CO3DDataset(args.data, [category], args.split, image_size, 2, jitter=False, fixed_orders=True)
        for s, entry in enumerate(dataset.sequences):
            if args.sequences and entry.name not in args.sequences:
                continue
            whole = dataset.get_set(s, list(range(len(entry.frames))))
            result = stream_sequence(args.data, whole, predictor, args)
            results.append(result)
            print(
                f"{entry.name:40s} reached {result['reached']:3d}/{result['frames']} "
                f"acc15 {100 * result['acc15_all_pairs']:5.1f} %  "
                f"update median {1000 * np.median(result['update_s']):.0f} ms",
                flush=True,
            )
    summary = summarise(results)
    print(json.dumps(summary, indent=2))
    meta = {
        "command": args.command_line,
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "hardware": describe_hardware(),
        "model": "none (the identity where the matches do not reach)" if args.no_model else str(args.checkpoint),
        "features": {"max_side": args.max_side, "max_features": args.max_features, "contrast": args.contrast},
        "support": vars(SupportModel()),
    }
    document = {"meta": meta, "summary": summary, "sequences": results}
    if args.fit:
        fitted = fit_support(results)
        print("support fit:", fitted)
        document["support_fit"] = vars(fitted)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(document, indent=1))
    return 0


def summarise(results: list[dict]) -> dict:
    confidence = np.concatenate([r["confidence"][1:] for r in results])
    right = np.concatenate([np.array(r["frame_error_deg"][1:]) < 15.0 for r in results])
    updates = np.concatenate([r["update_s"] for r in results])
    return {
        "sequences": len(results),
        "frames": int(sum(r["frames"] for r in results)),
        "acc15_all_pairs_mean": float(np.mean([r["acc15_all_pairs"] for r in results])),
        "frames_reached": float(np.mean(np.concatenate([r["reached_mask"] for r in results]))),
        "frame_top1_within_15": float(right.mean()),
        "confidence_auroc": auroc(confidence, right),
        "update_ms_median": float(1000 * np.median(updates)),
        "update_ms_p90": float(1000 * np.percentile(updates, 90)),
    }
