"""Which probabilities go with MM's answers? One forward over a val sample, each candidate calibrator scored on it.

MM (model/postprocess.py, at the discriminator's top `--candidates`) picks each image's answer. Its confidence is the
probability within 15 degrees of that answer, judged by the 15-bin ECE against "the answer within 15 degrees of the
truth". Three families of probabilities:
- `mm`: the softmax of MM's own log density / T (over the candidates);
- `mixture`: (1 - a) x that + a x the discriminator's softmax at its fitted temperature `--discriminator-t`;
- `discriminator`: the discriminator's softmax / T, MM only ordering (what is served).

    python experiments/mm_calibration_study.py --checkpoint model/weights/aden_cpu.safetensors \\
        --data ~/.cache/aden-learn/render-v2 --discriminator-t 3.2386 --out docs/learning/ship/mm-calibration.json

Every class of object, every non-reference image of the evaluation protocol's sets (N = 2..8).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.calibration import expected_calibration_error  # noqa: E402
from model.data.co3d_format import list_categories  # noqa: E402
from model.evaluation.evaluate import evaluate  # noqa: E402
from model.geometry import geodesic_distance, pairwise_quaternion_distance  # noqa: E402
from model.hardware import describe_hardware  # noqa: E402
from model.inference import PosePredictor  # noqa: E402
from model.postprocess import hypothesis_log_scores  # noqa: E402

LIMIT = math.radians(15.0)


class Recorder:
    """evaluate()'s recorder hook: per non-reference image, its logits, MM's scores, its hypotheses and which lie
    near the truth."""

    def __init__(self, candidates: int) -> None:
        self.candidates = candidates
        self.logits, self.mm, self.quaternions, self.inside = [], [], [], []

    def add(self, outputs: dict, mask: torch.Tensor, truths: list[torch.Tensor]) -> None:
        mm = hypothesis_log_scores(outputs, "mm", candidates=self.candidates)
        for b, truth in enumerate(truths):
            n = len(truth)
            self.logits.append(outputs["pred_logits"][b, 1:n].double())
            self.mm.append(mm[b, 1:n].double())
            self.quaternions.append(outputs["pred_quaternions"][b, 1:n].float())
            rotations = outputs["pred_rotations"][b, 1:n].float()
            self.inside.append(geodesic_distance(rotations, truth[1:, None].float()) < LIMIT)

    def summary(self) -> dict:
        return {}


def score(log_probabilities: torch.Tensor, quaternions: torch.Tensor, inside: torch.Tensor) -> dict:
    """The answer: the most probable hypothesis; its confidence: the probability within 15 degrees of it."""
    best = log_probabilities.argmax(-1)
    return score_answer(log_probabilities, best, quaternions, inside)


def score_answer(log_probabilities, best, quaternions, inside) -> dict:
    rows = torch.arange(len(best))
    answer = quaternions[rows, best][:, None]
    near = pairwise_quaternion_distance(answer, quaternions)[:, 0] < LIMIT
    confidence = (log_probabilities.exp() * near).sum(-1).clamp(0.0, 1.0)
    correct = inside[rows, best]
    return {
        "ece": expected_calibration_error(confidence, correct),
        "mean_confidence": float(confidence.mean()),
        "accuracy": float(correct.double().mean()),
    }


def study(recorder: Recorder, discriminator_t: float) -> dict:
    logits, mm = torch.cat(recorder.logits), torch.cat(recorder.mm)
    quaternions, inside = torch.cat(recorder.quaternions), torch.cat(recorder.inside)
    discriminator = torch.log_softmax(logits / discriminator_t, -1)
    out: dict = {"images": len(mm), "mm": [], "mixture": [], "discriminator": []}
    for t in (1.0, 3.0, 10.0, 100.0, 1e4):
        own = torch.log_softmax(mm / t, -1)
        out["mm"].append({"temperature": t, **score(own, quaternions, inside)})
        for a in (0.1, 0.3, 0.5):
            mixed = torch.logaddexp(math.log(1 - a) + own, math.log(a) + discriminator)
            out["mixture"].append({"temperature": t, "weight": a, **score(mixed, quaternions, inside)})
    answers = mm.argmax(-1)  # MM's answer; the discriminator's probabilities (what is served)
    for t in sorted({1.0, 2.0, discriminator_t, 5.0, 8.0}):
        probabilities = torch.log_softmax(logits / t, -1)
        out["discriminator"].append({"temperature": t, **score_answer(probabilities, answers, quaternions, inside)})
    out["discriminator_alone"] = score(discriminator, quaternions, inside)  # its own answer, for comparison
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--discriminator-t", type=float, required=True, help="the discriminator's fitted temperature")
    parser.add_argument("--candidates", type=int, default=50)
    parser.add_argument("--max-sequences", type=int, default=4)
    parser.add_argument("--orders", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    predictor = PosePredictor.from_checkpoint(args.checkpoint)
    recorder = Recorder(args.candidates)
    categories = list_categories(args.data)
    evaluate(
        predictor,
        args.data,
        categories,
        num_orders=args.orders,
        max_sequences=args.max_sequences,
        split="val",
        recorder=recorder,  # type: ignore[arg-type]
    )
    result = {
        **study(recorder, args.discriminator_t),
        "meta": {
            "command": " ".join(sys.argv),
            "checkpoint": str(args.checkpoint),
            "candidates": args.candidates,
            "threads": torch.get_num_threads(),
            "hardware": describe_hardware(),
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "meta"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
