"""Does MM rank better with its mixture's weights or widths changed? One forward over a val sample, each variant of
the served ranking (MM at the discriminator's top 50 candidates) compared on it.

The served MM weights each of the M components by the discriminator's raw softmax and gives it the generator's own
predicted width. Two knobs, each a ranking choice that val can settle without training:
- `tau`: the weights are softmax(logits / tau): large tau tends to the density of the samples alone (KDE with the
  predicted widths), small tau to the discriminator's own top-1;
- `scale`: every width multiplied by it (the generator's predicted widths, or, for a model that predicts none,
  the one fixed bandwidth of model/postprocess.py).

    python experiments/mm_weights_study.py --data ~/.cache/aden-learn/render-v2 --split val --max-sequences 4 \\
        --checkpoint model/weights/aden_cpu.safetensors --out docs/learning/e2e-ranking/mm-weights.json

Per variant: Acc@15 of each non-reference image's top-1 (every class of object) and how often it agrees within 1
degree with the served MM's (tau 1, scale 1).
"""

from __future__ import annotations

import inspect
import json
import math
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments.mm_candidates_study import run_study, study_parser  # noqa: E402
from model.inference import PosePredictor  # noqa: E402
from model.postprocess import hypothesis_log_scores  # noqa: E402

SERVED = "tau 1 scale 1"
BANDWIDTH = inspect.signature(hypothesis_log_scores).parameters["bandwidth"].default  # the served width


def reweighted_mm(outputs: dict, tau: float, scale: float, candidates: int) -> torch.Tensor:
    """MM at the discriminator's top `candidates` (dividing the logits by tau > 0 keeps which they are), its weights
    softmax(logits / tau), its widths times `scale`."""
    changed = {**outputs, "pred_logits": outputs["pred_logits"] / tau}
    if outputs.get("pred_log_scales") is not None:  # the generator's own widths
        changed["pred_log_scales"] = outputs["pred_log_scales"] + math.log(scale)
    # A model without them (predict_mixture_scale off, the shipped one) has one width for all: the bandwidth's.
    return hypothesis_log_scores(changed, "mm", bandwidth=BANDWIDTH * scale, candidates=candidates)


def variants(taus: list[float], scales: list[float], candidates: int) -> dict:
    table = {"discriminator": lambda o: hypothesis_log_scores(o, "discriminator")}
    for tau in taus:
        for scale in scales:
            label = f"tau {tau:g} scale {scale:g}"
            table[label] = lambda o, t=tau, s=scale: reweighted_mm(o, t, s, candidates)
    return table


def main() -> int:
    parser = study_parser(__doc__)
    parser.add_argument("--candidates", type=int, default=50)
    parser.add_argument("--taus", type=float, nargs="+", default=[0.5, 1.0, 2.0, 4.0])
    parser.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0, 2.0])
    args = parser.parse_args()
    if 1.0 not in args.taus or 1.0 not in args.scales:
        raise SystemExit("error: --taus and --scales must hold 1 (the served ranking, the reference)")

    def table_of(predictor: PosePredictor) -> dict:
        if predictor.model.config.num_hypotheses < args.candidates:
            raise SystemExit(f"error: --candidates {args.candidates} is more than the model's hypotheses")
        return variants(args.taus, args.scales, args.candidates)

    result = run_study(args, table_of, SERVED)
    result["meta"]["candidates"] = args.candidates
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    for label, row in result["rankings"].items():
        print(f"{label:22s} acc15 {row['acc15']:5.1f}  agrees {row['agrees_with_mm']:5.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
