"""`aden train`: trains a preset on a CO3D v2 root (real CO3D or `aden render` output)."""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

import torch

from model.aden import ADen, fit_feature_norm
from model.checkpoint import load_checkpoint
from model.config import PRESETS, get_preset
from model.criterion import ADenCriterion
from model.data.co3d import CROP_JITTERS, CO3DDataset
from model.portable_paths import portable
from model.training.feature_cache import StemCache, build_stem_cache, cached_features, image_features
from model.training.grow import fit_matcher_norm, grown_state
from model.training.loop import TrainConfig, bf16_supported, is_main_process, train
from model.training.sources import CachedStemSource, ImageSetSource

log = logging.getLogger("aden.train")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, required=True, help="CO3D v2 root (e.g. made by `aden render`)")
    parser.add_argument("--out", type=Path, required=True, help="run folder: checkpoint, state, TensorBoard logs")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    parser.add_argument("--categories", nargs="*", default=None, help="default: every category in --data")
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--batch-size", type=int, default=8, help="sets per batch")
    parser.add_argument("--n-range", type=int, nargs=2, default=(2, 10), metavar=("MIN", "MAX"))
    parser.add_argument("--lr", type=float, default=1e-4)
    parser.add_argument("--lr-schedule", choices=("constant", "cosine"), default="constant")
    parser.add_argument("--warmup-steps", type=int, default=0)
    parser.add_argument("--bf16", choices=("auto", "on", "off"), default="auto", help="auto: when the CPU has AMX")
    parser.add_argument("--stem-blocks", type=int, default=0, help="freeze and cache this many backbone blocks")
    parser.add_argument("--variants", type=int, default=4, help="cached crops per frame (0: eval crop, rest jittered)")
    parser.add_argument(
        "--crop-jitter",
        choices=CROP_JITTERS,
        default="relpose",
        help="relpose: RelPose++'s jitter on variants 1.. (variant 0 the evaluation crop); sloppy: every variant "
        "(0 too) cropped around a sloppy box, as `aden evaluate --boxes jitter` draws them (the error of a user's "
        "tap or the box finder)",
    )
    parser.add_argument("--cache", type=Path, default=None, help="stem cache file (built when missing)")
    parser.add_argument(
        "--matcher-cache",
        type=Path,
        default=None,
        help="with --stem-blocks and ModelConfig.matcher_features: the matcher's maps of the stem cache's crops "
        "(experiments/matcher_feature_cache.py)",
    )
    parser.add_argument("--workers", type=int, default=1, help="data-loading processes")
    parser.add_argument("--checkpoint-every", type=int, default=500)
    parser.add_argument(
        "--pca-basis",
        type=Path,
        default=None,
        help="ModelConfig.pca_channels: the projection's PCA (safetensors: mean, basis), as "
        "experiments/reduced_cache.py writes beside its cache; needed unless --init gives the weights",
    )
    parser.add_argument("--device", default="cpu", help="where the model trains: cpu, cuda, cuda:1 ...")
    parser.add_argument(
        "--max-minutes", type=float, default=0.0, help="stop (and save) once this much wall clock is spent; 0: none"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resume", action="store_true", help="continue from --out/state.pt")
    parser.add_argument(
        "--init", type=Path, default=None, help="start from this checkpoint's weights (fine-tuning; same architecture)"
    )
    parser.add_argument(
        "--loss", type=json.loads, default={}, help="LossConfig overrides as JSON, e.g. '{\"generator_topk\": 10}'"
    )
    parser.add_argument(
        "--model", type=json.loads, default={}, help="ModelConfig overrides as JSON, e.g. '{\"num_hypotheses\": 1}'"
    )


def with_queries_of(initial: dict, fresh: dict) -> dict:
    """`initial`'s weights with its generator queries resized to `fresh`'s M: the first min(M, M') are the
    checkpoint's, any others keep their fresh N(0, 1) initialisation (growing M, as the sample-efficiency curve
    needs beyond the trained M)."""
    key = "generator.queries.weight"
    queries, target = initial[key], fresh[key].clone()
    kept = min(len(queries), len(target))
    target[:kept] = queries[:kept]
    return {**initial, key: target}


def matcher_cache(args: argparse.Namespace, config) -> StemCache | None:
    """The matcher's cached maps a frozen-stem run of a model with `matcher_features` reads beside the stem cache."""
    if config.matcher_features is None:
        if args.matcher_cache is not None:
            raise SystemExit("error: --matcher-cache needs ModelConfig.matcher_features (--model)")
        return None
    if args.matcher_cache is None or not args.matcher_cache.is_file():
        raise SystemExit(
            "error: matcher_features with --stem-blocks needs --matcher-cache, an existing cache of the matcher's "
            "maps of the same crops (experiments/matcher_feature_cache.py)"
        )
    return StemCache.load(args.matcher_cache)


def setup_distributed() -> int:
    """Joins a torchrun group when launched by one (gloo on CPU, nccl on GPU); returns this rank."""
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend)
        return torch.distributed.get_rank()
    return 0


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    rank = setup_distributed()
    torch.manual_seed(args.seed)  # identical initial weights on every rank
    preset = get_preset(args.preset)
    try:
        loss_config = preset.loss.replace(**args.loss)
        model_config = preset.model.replace(**args.model)
    except (TypeError, ValueError) as error:
        raise SystemExit(f"error: --loss / --model: {error}") from error
    model = ADen(model_config)
    grown = False
    if args.init is not None:
        initial = load_checkpoint(args.init)
        grown = model_config.matcher_features is not None and initial.config.matcher_features is None
        if grown:  # the checkpoint's model with a matcher's map added, its new input columns at zero
            try:
                model.load_state_dict(grown_state(initial, model))
            except ValueError as error:
                raise SystemExit(f"error: --init {args.init}: {error}") from error
        else:
            # Everything but M must match: a model with more (or fewer) queries starts from the checkpoint's first.
            same = {"pretrained_backbone": model_config.pretrained_backbone}
            same["num_hypotheses"] = model_config.num_hypotheses
            if initial.config.replace(**same, backbone_weights=None) != model_config.replace(backbone_weights=None):
                raise SystemExit(f"error: --init {args.init} has a different architecture ({initial.config.name})")
            model.load_state_dict(with_queries_of(initial.state_dict(), model.state_dict()))
    elif model_config.pca_channels:
        if args.pca_basis is None:
            raise SystemExit("error: pca_channels needs --pca-basis (or --init): the projection of the cache")
        from safetensors.torch import load_file

        from model.backbones import fit_pca_projection

        pca = load_file(str(args.pca_basis))
        fit_pca_projection(model.backbone, pca["mean"], pca["basis"])
    dataset = CO3DDataset(
        args.data,
        args.categories,
        "train",
        model_config.image_size,
        tuple(args.n_range),
        jitter=True,
        crop_jitter=args.crop_jitter,
    )
    bf16 = {"on": True, "off": False, "auto": bf16_supported()}[args.bf16]
    if args.stem_blocks:
        jitter_name = "" if args.crop_jitter == "relpose" else f"_{args.crop_jitter}"
        cache_path = args.cache or args.out / f"stem_cache_{args.stem_blocks}x{args.variants}{jitter_name}.safetensors"
        if cache_path.is_file():
            cache = StemCache.load(cache_path)
        else:
            cache = build_stem_cache(
                dataset,
                model,
                args.stem_blocks,
                args.variants,
                args.seed,
                args.workers,
                jitter_all=args.crop_jitter == "sloppy",
            )
            if is_main_process():
                cache_path.parent.mkdir(parents=True, exist_ok=True)
                cache.save(cache_path)
        for parameter in model.backbone.net.features[: args.stem_blocks].parameters():
            parameter.requires_grad_(False)
        matcher = matcher_cache(args, model_config)
        source = CachedStemSource(cache, args.batch_size, tuple(args.n_range), args.seed, rank, matcher)
        if model_config.feature_norm and args.init is None:
            fit_feature_norm(model, cached_features(model, cache, matcher=matcher))
        elif model_config.feature_norm and grown and matcher is not None:
            fit_matcher_norm(model, matcher.maps[0][:: max(1, matcher.maps.shape[1] // 8192)])
    else:
        if args.matcher_cache is not None:
            raise SystemExit(
                "error: --matcher-cache goes with --stem-blocks (end to end, the matcher runs on the crops)"
            )
        source = ImageSetSource(dataset, args.batch_size, tuple(args.n_range), args.seed, args.workers, rank)
        if model_config.feature_norm and args.init is None:
            fit_feature_norm(model, image_features(model, dataset))
    config = TrainConfig(
        steps=args.steps,
        lr=args.lr,
        lr_schedule=args.lr_schedule,
        warmup_steps=args.warmup_steps,
        bf16=bf16,
        checkpoint_every=args.checkpoint_every,
        seed=args.seed,
        max_seconds=60.0 * args.max_minutes,
    )
    recipe = {"command": args.command_line, "data": portable(str(args.data)), "seed": args.seed}
    final = train(
        model,
        ADenCriterion(loss_config),
        source,
        config,
        args.out,
        source.start_block,
        args.resume,
        {"recipe": json.dumps(recipe), "loss_config": json.dumps(loss_config.__dict__)},
        device=args.device,
    )
    if is_main_process():
        print(json.dumps({"final_running": final, "out": str(args.out)}, indent=2))
    return 0
