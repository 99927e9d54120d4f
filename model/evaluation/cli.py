"""`aden evaluate`: the paper's metrics for a checkpoint on a CO3D v2 root, as JSON and a markdown table."""

from __future__ import annotations

import argparse
import json
import time
from datetime import datetime, timezone
from pathlib import Path

import torch

from model.checkpoint import SHIPPED_CHECKPOINT, SHIPPED_FINDER, read_metadata
from model.data.co3d import BOX_MODES
from model.data.co3d_format import list_categories
from model.evaluation.evaluate import HypothesisSource, evaluate
from model.evaluation.report import markdown_table
from model.fast_path import PRECISION_CHOICES
from model.grid_scoring import RotationGrid
from model.hardware import bf16_supported, describe_hardware
from model.inference import PosePredictor
from model.onnx_int8 import file_sha256
from model.portable_paths import portable
from model.two_view.settings import DEFAULT_WEIGHT, GEOMETRY_MODES, GUIDED_RANKINGS, GeometrySettings


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, required=True, help="CO3D v2 root")
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    parser.add_argument("--categories", nargs="*", default=None, help="default: every category in --data")
    parser.add_argument("--n", type=int, nargs="+", default=list(range(2, 9)), help="set sizes (paper: 2..8)")
    parser.add_argument("--orders", type=int, default=5, help="fixed orders per sequence (protocol: 5)")
    parser.add_argument(
        "--ranking",
        choices=("discriminator", "kde", "mm"),
        default=None,
        help="default: the checkpoint's stored ranking (the discriminator's when it has none)",
    )
    parser.add_argument(
        "--candidates",
        type=int,
        default=None,
        help="a density ranking scores the discriminator's top K only (default: the checkpoint's with its ranking, "
        "else all M)",
    )
    hypotheses = parser.add_mutually_exclusive_group()
    hypotheses.add_argument("--hypotheses", type=int, default=None, help="score only the first M generated ones")
    hypotheses.add_argument("--grid", type=int, default=None, help="score a super-Fibonacci grid of K rotations")
    parser.add_argument(
        "--precision",
        choices=(*PRECISION_CHOICES, "int8"),
        default="fp32",
        help="fp32, bf16 (autocast) or auto (bf16 where the CPU/GPU has it natively): the same harness for both; "
        "int8 (with --runtime onnxruntime): the backbone's int8 graph from the graph cache (`aden quantize`)",
    )
    parser.add_argument(
        "--runtime",
        choices=("torch", "onnxruntime"),
        default="torch",
        help="what runs the backbone: torch, or ONNX Runtime (fp32, or int8 with --precision int8; the fusion and "
        "heads stay torch fp32), as `aden serve --runtime`",
    )
    parser.add_argument(
        "--onnx-cache",
        type=Path,
        default=None,
        help="where --precision int8 finds the int8 graph (default: .onnx-cache beside the checkpoint, as the server)",
    )
    parser.add_argument(
        "--boxes",
        choices=BOX_MODES,
        default="none",
        help="what the crops are drawn around: none (the photos alone, as users send them: the service's box finder "
        "finds the object, its crops), mask (the object's mask box, the paper's protocol) or jitter (the mask box made "
        "sloppy: sides up to 20 %% off, the centre up to 10 %%)",
    )
    parser.add_argument("--box-finder", type=Path, default=SHIPPED_FINDER, help="the finder's weights (--boxes none)")
    parser.add_argument(
        "--no-box-finder",
        action="store_true",
        help="with --boxes none: crop each photo's centred square, as the service did before it found boxes",
    )
    parser.add_argument(
        "--preprocess",
        choices=("recipe", "service"),
        default=None,
        help="crop with the recipe (Pillow, as in training) or as the service does (its decoding of the photo "
        "file: draft mode, snapped square, torch's resize): the served path's accuracy. Default: service with "
        "--boxes none (the only choice there), recipe otherwise",
    )
    parser.add_argument("--max-sequences", type=int, default=None, help="first test sequences per category only")
    parser.add_argument(
        "--symmetry-class",
        choices=("symmetric", "well-posed"),
        default=None,
        help="only the sequences of objects of this class (data v2's labels); --max-sequences counts those",
    )
    parser.add_argument(
        "--split",
        choices=("test", "val", "train", "test_seen"),
        default="test",
        help="test; val (held-out objects for calibration); train (the overfitting check, same protocol); "
        "test_seen (new sequences of training objects, data v2)",
    )
    parser.add_argument(
        "--geometry",
        choices=GEOMETRY_MODES,
        default="off",
        help="off: the model alone; on: its hypotheses guided by the photos' SIFT matches (model/two_view); only: "
        "the matches alone (each image's essential-matrix rotation to image 1)",
    )
    parser.add_argument(
        "--geometry-weight",
        type=float,
        default=DEFAULT_WEIGHT,
        help="log-probability bonus per unit of log-likelihood (the logit gains temperature x this)",
    )
    parser.add_argument(
        "--geometry-translation",
        choices=("best", "hypothesis"),
        default="best",
        help="the translation a rotation is scored with: the best fit to the matches, or the hypothesis's own",
    )
    parser.add_argument(
        "--geometry-ranking",
        choices=GUIDED_RANKINGS,
        default=GeometrySettings.ranking,
        help="what orders a guided photo's hypotheses: the discriminator's guided logits, or the model's own ranking "
        "(MM for the shipped model) weighted by them",
    )
    parser.add_argument(
        "--geometry-min-mass",
        type=float,
        default=GeometrySettings.min_model_mass,
        help="the model's veto: matches guide a photo only where the model's tempered softmax puts this mass within "
        "--geometry-model-radius of their rotation (0: no veto)",
    )
    parser.add_argument("--geometry-model-radius", type=float, default=GeometrySettings.model_radius_deg)
    parser.add_argument(
        "--geometry-min-ratio",
        type=float,
        default=GeometrySettings.min_model_ratio,
        help="the relative veto: that mass at least this share of the most the model puts that near any of its own "
        "hypotheses (0: none)",
    )
    parser.add_argument("--out", type=Path, required=True, help="results JSON (a .md table is written beside it)")
    parser.add_argument(
        "--reliability",
        type=Path,
        default=None,
        metavar="PNG",
        help="draw the reliability diagram (raw softmax, and the checkpoint's temperature when it has one)",
    )


def run(args: argparse.Namespace) -> int:
    if not args.checkpoint.is_file():
        raise SystemExit(f"error: checkpoint {args.checkpoint} not found")
    predictor = onnx_backbone_predictor(args) if args.runtime == "onnxruntime" else None
    if predictor is None:
        if args.precision == "int8":
            raise SystemExit("error: --precision int8 runs on ONNX Runtime: add --runtime onnxruntime")
        predictor = PosePredictor.from_checkpoint(args.checkpoint, precision=args.precision)
    if args.ranking is not None and args.ranking != predictor.ranking:  # another ranking: at all M
        predictor.ranking, predictor.candidates = args.ranking, None
    if args.grid is not None and args.ranking is None:  # a uniform grid has no density of samples to rank by
        predictor.ranking, predictor.candidates = "discriminator", None
    if args.candidates is not None:
        if predictor.ranking == "discriminator" or args.candidates < 1:
            raise SystemExit("error: --candidates (>= 1) goes with a density ranking (--ranking mm or kde)")
        predictor.candidates = args.candidates
    categories = args.categories or list_categories(args.data)
    started = time.time()
    if args.hypotheses is not None and not 1 <= args.hypotheses <= predictor.config.num_hypotheses:
        raise SystemExit(f"error: --hypotheses must be in 1..{predictor.config.num_hypotheses}")
    if args.grid is not None and args.grid < 1:
        raise SystemExit("error: --grid must be >= 1")
    if args.reliability is not None and (predictor.ranking != "discriminator" or args.grid is not None):
        raise SystemExit("error: --reliability needs the discriminator's ranking of generated hypotheses")
    if args.preprocess is None:
        args.preprocess = "service" if args.boxes == "none" else "recipe"
    if args.boxes == "none" and args.preprocess != "service":
        raise SystemExit("error: --boxes none crops as the service does (it finds the box): use --preprocess service")
    if args.boxes == "none" and predictor.photos_temperature is not None:
        # As served: photos sent without boxes get the temperature fitted on them (model/photos_temperature.py).
        predictor.temperature = predictor.photos_temperature
    finder = None
    if args.boxes == "none" and not args.no_box_finder:
        from model.box_finder.runtime import BoxFinder

        finder = BoxFinder(args.box_finder)
    grid = RotationGrid(args.grid) if args.grid else None
    source = HypothesisSource(args.hypotheses, grid)
    results = evaluate(
        predictor,
        args.data,
        categories,
        args.n,
        args.orders,
        True,
        source,
        args.max_sequences,
        args.preprocess,
        args.split,
        args.geometry,
        GeometrySettings(
            weight=args.geometry_weight,
            translation=args.geometry_translation,
            ranking=args.geometry_ranking,
            min_model_mass=args.geometry_min_mass,
            model_radius_deg=args.geometry_model_radius,
            min_model_ratio=args.geometry_min_ratio,
        ),
        symmetry_classes=None if args.symmetry_class is None else (args.symmetry_class,),
        boxes=args.boxes,
        finder=finder,
    )
    results["meta"] = {
        "command": args.command_line,
        "checkpoint": portable(str(args.checkpoint)),
        "trained": trained_provenance(args.checkpoint),
        "model": predictor.config.name,
        "ranking": predictor.ranking,
        "candidates": predictor.candidates,
        "precision": args.precision if args.runtime == "onnxruntime" else predictor.precision,
        "runtime": args.runtime,
        "checkpoint_sha256": file_sha256(args.checkpoint),
        "preprocess": args.preprocess,
        "boxes": args.boxes,
        "box_finder": finder.describe() if finder is not None else None,
        "hypotheses": source.describe(),
        "max_sequences": args.max_sequences,
        "symmetry_class": args.symmetry_class,
        "split": args.split,
        "geometry": args.geometry,
        "geometry_weight": args.geometry_weight,
        "geometry_translation": args.geometry_translation,
        "geometry_ranking": args.geometry_ranking,
        "geometry_min_mass": args.geometry_min_mass,
        "geometry_model_radius": args.geometry_model_radius,
        "geometry_min_ratio": args.geometry_min_ratio,
        "temperature": predictor.temperature,
        "orders": args.orders,
        "n": args.n,
        "data": portable(str(args.data)),
        "hardware": describe_hardware(),
        "bf16_native": bf16_supported(),  # bf16 is another code path where the CPU has it: perf/report.py other_host
        "torch": torch.__version__,
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "seconds": round(time.time() - started, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    args.out.with_suffix(".md").write_text(markdown_table(results))
    print(markdown_table(results))
    if args.reliability is not None:
        from model.evaluation.reliability_plot import reliability_diagram

        title = f"{args.checkpoint.name} on {args.data.name} ({args.split})"
        print(f"reliability diagram: {reliability_diagram(results['calibration'], args.reliability, title)}")
    return 0


def onnx_backbone_predictor(args: argparse.Namespace) -> PosePredictor:
    """The checkpoint's predictor (fp32) with its backbone run by ONNX Runtime: the fp32 export, or the int8 graph
    of `aden quantize` from the graph cache (refused where it was made from other weights)."""
    from model.onnx_int8 import Int8Unavailable, OnnxBackbone, file_sha256, fp32_backbone_session, load_int8_session
    from model.onnx_runtime import default_cache_dir

    if args.precision not in ("fp32", "int8"):
        raise SystemExit("error: --runtime onnxruntime runs fp32 or int8")
    predictor = PosePredictor.from_checkpoint(args.checkpoint, precision="fp32")
    threads = torch.get_num_threads()
    if args.precision == "int8":
        cache = args.onnx_cache or default_cache_dir(args.checkpoint)
        try:
            session = load_int8_session(cache, file_sha256(args.checkpoint), threads)
        except Int8Unavailable as error:
            raise SystemExit(f"error: {error}") from error
    else:
        session = fp32_backbone_session(predictor.model, threads)
    predictor.model.backbone = OnnxBackbone(session)
    return predictor


def trained_provenance(checkpoint: Path) -> dict[str, str]:
    """How far the checkpoint was trained (its objective, steps and, for a long run, phase and hours): a checkpoint
    path such as a long run's checkpoint is replaced as its run goes on, so the result says which."""
    meta = read_metadata(checkpoint)
    out = {k: meta[k] for k in ("phase", "train_steps", "train_hours") if k in meta}
    if "loss_config" in meta:
        out["objective"] = json.loads(meta["loss_config"]).get("objective", "")
    return out
