"""Can MM rank at a few candidates instead of all M? One forward over a val sample, every ranking compared on it.

MM's density at all M = 500 hypotheses costs 500 x 500 distances an image (~43 ms a set on 2 cores). Two cheaper
spellings, each scored here against the full MM on the same hypotheses:
- `candidates K` (model/postprocess.py): the density at the discriminator's top K only, still against all M
  components; the others get probability 0.
- `components K`: the mixture of the discriminator's top K components alone (weights renormalised), at all M.

    python experiments/mm_candidates_study.py --data ~/.cache/aden-learn/render-v2 --split val --max-sequences 4 \\
        --checkpoint $ADEN_LEARN_HOME/e2e/run.safetensors --out docs/learning/e2e-ranking/mm-candidates.json

Per ranking: Acc@15 of each non-reference image's top-1 to the truth (every class of object: the study has no
symmetry labels; the chosen one is then checked well-posed by `aden evaluate`), how often its top-1 is within 1
degree of the full MM's, and the median milliseconds a batch of sets spent scoring.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.data.co3d_format import list_categories  # noqa: E402
from model.density import mixture_log_density  # noqa: E402
from model.evaluation.evaluate import evaluate  # noqa: E402
from model.geometry import geodesic_distance, pairwise_quaternion_distance  # noqa: E402
from model.hardware import describe_hardware  # noqa: E402
from model.inference import PosePredictor  # noqa: E402
from model.portable_paths import portable  # noqa: E402
from model.postprocess import hypothesis_log_scores  # noqa: E402

LIMIT = math.radians(15.0)
AGREE = math.radians(1.0)


def components_log_scores(outputs: dict, count: int) -> torch.Tensor:
    """The mixture of the discriminator's top `count` components (renormalised), evaluated at all M hypotheses."""
    logits = outputs["pred_logits"]
    index = logits.topk(count, dim=-1).indices
    quaternions = outputs["pred_quaternions"]
    kept = quaternions.take_along_dim(index[..., None], dim=2)
    log_weights = torch.log_softmax(logits.gather(-1, index), dim=-1)
    scales = outputs.get("pred_log_scales")
    log_scales = scales.gather(-1, index) if scales is not None else math.log(0.13)
    return mixture_log_density(pairwise_quaternion_distance(quaternions, kept), log_weights, log_scales)


def rankings(counts: list[int]) -> dict:
    """label -> outputs -> (B, N, M) scores."""
    table = {
        "discriminator": lambda o: hypothesis_log_scores(o, "discriminator"),
        "mm": lambda o: hypothesis_log_scores(o, "mm"),
    }
    for k in counts:
        table[f"mm candidates {k}"] = lambda o, k=k: hypothesis_log_scores(o, "mm", candidates=k)
        table[f"mm components {k}"] = lambda o, k=k: components_log_scores(o, k)
    return table


class StudyRecorder:
    """evaluate()'s recorder hook: every batch of sets ranked every way of `table` (label -> outputs -> scores),
    each top-1 compared with the truth and with the `reference` ranking's."""

    def __init__(self, table: dict, reference: str = "mm") -> None:
        self.rankings = table
        self.reference = reference
        self.correct: dict[str, list[torch.Tensor]] = {label: [] for label in self.rankings}
        self.agree: dict[str, list[torch.Tensor]] = {label: [] for label in self.rankings}
        self.milliseconds: dict[str, list[float]] = {label: [] for label in self.rankings}

    def add(self, outputs: dict, mask: torch.Tensor, truths: list[torch.Tensor]) -> None:
        rotations = outputs["pred_rotations"].float()
        best: dict[str, torch.Tensor] = {}
        for label, score in self.rankings.items():
            started = time.perf_counter()
            top = score(outputs).argmax(-1)  # (B, N)
            self.milliseconds[label].append(1000 * (time.perf_counter() - started))
            best[label] = rotations.take_along_dim(top[..., None, None, None], dim=2)[:, :, 0]
        for label, chosen in best.items():
            for b, truth in enumerate(truths):
                n = len(truth)
                self.correct[label].append(geodesic_distance(chosen[b, 1:n], truth[1:].float()) < LIMIT)
                agree = geodesic_distance(chosen[b, 1:n], best[self.reference][b, 1:n]) < AGREE
                self.agree[label].append(agree)

    def summary(self) -> dict:
        return {
            label: {
                "acc15": 100 * torch.cat(self.correct[label]).float().mean().item(),
                "agrees_with_mm": 100 * torch.cat(self.agree[label]).float().mean().item(),
                "images": int(torch.cat(self.correct[label]).numel()),
                "median_ms_per_batch": statistics.median(self.milliseconds[label]),
            }
            for label in self.rankings
        }


def run_study(args: argparse.Namespace, table_of, reference: str) -> dict:
    """One forward of the sample (--data, --split, --max-sequences, --orders) ranked every way of
    `table_of(predictor)`, each against `reference`: the record both MM studies write."""
    predictor = PosePredictor.from_checkpoint(args.checkpoint)
    recorder = StudyRecorder(table_of(predictor), reference)
    evaluate(
        predictor,
        args.data,
        list_categories(args.data),
        num_orders=args.orders,
        max_sequences=args.max_sequences,
        split=args.split,
        recorder=recorder,  # type: ignore[arg-type]
    )
    return {
        "rankings": recorder.summary(),
        "meta": {
            "command": portable(" ".join(sys.argv)),
            "checkpoint": str(args.checkpoint),
            "temperature": predictor.temperature,
            "split": args.split,
            "max_sequences": args.max_sequences,
            "orders": args.orders,
            "threads": torch.get_num_threads(),
            "hardware": describe_hardware(),
        },
    }


def study_parser(description: str) -> argparse.ArgumentParser:
    """The sample and checkpoint arguments of run_study, and --out."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--split", default="val")
    parser.add_argument("--max-sequences", type=int, default=4)
    parser.add_argument("--orders", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    return parser


def main() -> int:
    parser = study_parser(__doc__)
    parser.add_argument("--counts", type=int, nargs="+", default=[25, 50, 100, 200])
    args = parser.parse_args()
    result = run_study(args, lambda predictor: rankings(args.counts), "mm")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    for label, row in result["rankings"].items():
        print(
            f"{label:22s} acc15 {row['acc15']:5.1f}  agrees {row['agrees_with_mm']:5.1f}  "
            f"{row['median_ms_per_batch']:7.1f} ms/batch"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
