"""`aden calibrate`: fit a ranking's softmax temperature on held-out sets and store it in a checkpoint.

The temperature is the discriminator's (its softmax gives the modes and mass_within_15deg under every ranking).
--ranking mm --candidates K also stores that ranking in the checkpoint (`ranking`, model/checkpoint.py), which the
predictor, and so the service, then ranks by; the record's reliability figures are then those of its answers.

The sets are the evaluation protocol's (fixed orders, N = 2..8) on --split of --data; the objective is
model/calibration.py's (the negative log-likelihood of the probability the model puts within 15 degrees of the
truth). The checkpoint written to --out is --checkpoint's weights with `temperature` and `calibration` (how it was
fitted) added to its metadata; --out may be --checkpoint itself. With --photos-record (and --boxes none) the
checkpoint is left as it is: the fit is the temperature of photos sent without boxes, written beside it
(model/photos_temperature.py), and the ranking must be the checkpoint's own, the one it is served with.
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import datetime, timezone
from pathlib import Path

from model.calibration import CALIBRATION_DEG, TEMPERATURE_RANGE, fit_temperature, region_nll
from model.checkpoint import SHIPPED_CHECKPOINT, SHIPPED_FINDER, RankingChoice, write_calibrated, write_ranking
from model.data.co3d import BOX_MODES
from model.data.co3d_format import list_categories
from model.evaluation.calibration_eval import CalibrationRecorder
from model.evaluation.evaluate import evaluate
from model.hardware import describe_hardware
from model.inference import PosePredictor
from model.photos_temperature import write_photos_temperature
from model.portable_paths import portable

OBJECTIVE = (
    f"mean -log(probability within {CALIBRATION_DEG:g} deg of the truth); images with no hypothesis that close left out"
)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, required=True, help="CO3D v2 root holding the held-out sets")
    parser.add_argument(
        "--split", default="val", choices=("val", "test", "train", "test_seen"), help="the held-out split (val)"
    )
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--out", type=Path, default=None, help="the calibrated checkpoint (may be --checkpoint)")
    parser.add_argument(
        "--photos-record",
        action="store_true",
        help="with --boxes none: write the fit beside --checkpoint as the temperature of photos sent without boxes "
        "(<stem>.photos.json), instead of a calibrated copy (--out)",
    )
    parser.add_argument("--json", type=Path, default=None, help="the fit's record as JSON (default: beside --out)")
    parser.add_argument("--categories", nargs="*", default=None, help="default: every category in --data")
    parser.add_argument("--n", type=int, nargs="+", default=list(range(2, 9)), help="set sizes (paper: 2..8)")
    parser.add_argument("--orders", type=int, default=5, help="fixed orders per sequence (protocol: 5)")
    parser.add_argument("--max-sequences", type=int, default=None, help="first sequences per category only")
    parser.add_argument("--ranking", choices=("discriminator", "kde", "mm"), default="discriminator")
    parser.add_argument(
        "--candidates", type=int, default=None, help="a density ranking scores the discriminator's top K only"
    )
    parser.add_argument(
        "--boxes",
        choices=BOX_MODES,
        default="none",
        help="the crops the fit sees: none (the photos alone, as users send them: the box finder's, the service's "
        "crops; the default, so the confidence is calibrated on the served path), mask or jitter (aden evaluate)",
    )
    parser.add_argument("--box-finder", type=Path, default=SHIPPED_FINDER, help="the finder's weights (--boxes none)")


def run(args: argparse.Namespace) -> int:
    if not args.checkpoint.is_file():
        raise SystemExit(f"error: checkpoint {args.checkpoint} not found")
    if args.candidates is not None and (args.ranking == "discriminator" or args.candidates < 1):
        raise SystemExit("error: --candidates (>= 1) goes with a density ranking (--ranking mm or kde)")
    if args.photos_record and (args.boxes != "none" or args.out is not None):
        raise SystemExit("error: --photos-record fits photos sent without boxes: use --boxes none and no --out")
    if not args.photos_record and args.out is None:
        raise SystemExit("error: give --out (the calibrated checkpoint) or --photos-record")
    started = time.time()
    predictor = PosePredictor.from_checkpoint(args.checkpoint)
    if args.photos_record and (predictor.ranking, predictor.candidates) != (args.ranking, args.candidates):
        raise SystemExit(
            f"error: the checkpoint is served ranked by {predictor.ranking} at {predictor.candidates} candidates: "
            "fit its photos temperature with that --ranking and --candidates"
        )
    predictor.ranking, predictor.candidates = args.ranking, args.candidates
    stored = predictor.temperature
    predictor.temperature = 1.0  # the fit starts from the raw logits, whatever the checkpoint held
    recorder = CalibrationRecorder({"raw": 1.0}, keep_logits=True, ranking=args.ranking, candidates=args.candidates)
    categories = args.categories or list_categories(args.data)
    finder = None
    if args.boxes == "none":
        from model.box_finder.runtime import BoxFinder

        finder = BoxFinder(args.box_finder)
    results = evaluate(
        predictor,
        args.data,
        categories,
        args.n,
        args.orders,
        max_sequences=args.max_sequences,
        split=args.split,
        recorder=recorder,
        preprocess="service" if args.boxes == "none" else "recipe",
        boxes=args.boxes,
        finder=finder,
    )
    logits, inside = recorder.fit_inputs()
    temperature, used = fit_temperature(logits, inside)
    usable = inside.any(-1)
    record = {
        "ranking": args.ranking,
        "candidates": args.candidates,
        "temperature": temperature,
        "objective": OBJECTIVE,
        "search_range": list(TEMPERATURE_RANGE),
        "nll_raw": region_nll(logits[usable], inside[usable], 1.0),
        "nll_calibrated": region_nll(logits[usable], inside[usable], temperature),
        "images": int(len(logits)),
        "images_used": used,
        "hypotheses": int(logits.shape[-1]),
        "previous_temperature": stored,
        "data": portable(str(args.data)),
        "split": args.split,
        "boxes": args.boxes,
        "categories": len(categories),
        "max_sequences": args.max_sequences,
        "orders": args.orders,
        "n": args.n,
        "source_checkpoint": portable(str(args.checkpoint)),
        "command": args.command_line,
        "hardware": describe_hardware(),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "seconds": round(time.time() - started, 1),
    }
    if args.photos_record:
        written = write_photos_temperature(args.checkpoint, temperature, record)
    else:
        written = write_calibrated(args.checkpoint, args.out, temperature, record)
        if args.ranking != "discriminator":
            write_ranking(args.out, args.out, RankingChoice(args.ranking, args.candidates))
    summary = {**record, "raw_calibration": results["calibration"].get("raw", {})}
    target = args.json or written.with_suffix(".calibration.json")
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(json.dumps(summary, indent=2))
    print(
        f"temperature {temperature:.4g} ({args.ranking} ranking) "
        f"(NLL {record['nll_raw']:.4f} -> {record['nll_calibrated']:.4f} over "
        f"{used} of {record['images']} images of {args.split}); wrote {written} and {target}"
    )
    return 0
