"""`aden render-ood`: the out-of-domain validation set of issue 44 (docs/ood_val.md), in the CO3D v2 layout.

    aden render-ood OUT [--objects N] [--frames F] [--size PX] [--spp S] [--renderers R ...] [--workers W]
                        [--seed S] [--doc docs/ood_val.md] [--plan-only]

OUT receives what `aden render` writes (`<category>/{frame_annotations.jgz, sequence_annotations.jgz,
set_lists/set_lists_fewview_dev.json, <sequence>/images, <sequence>/masks, <sequence>/render.json}`, a
dataset_card.json and .md), one category per cell of the grid: {moderngl, mitsuba}_{train, new}_objects. The select
half is the set lists' "val" split and the report half their "test" split (each also listed under its own name):
`aden evaluate --data OUT --split val` scores select, `--split test` report.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from model.data.co3d_format import FEWVIEW_DEV_SET_LIST, SET_LIST_DIR
from model.data.render_pool import cpu_seconds, run_jobs

_worker = None


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", type=Path, nargs="?", help="output folder (the CO3D root); must be empty or absent")
    parser.add_argument("--objects", type=int, default=60, help="objects per column of the grid, one scene each")
    parser.add_argument("--frames", type=int, default=12, help="frames per sequence (data v2: 12)")
    parser.add_argument("--size", type=int, default=224, help="long image side in pixels, 4:3 (data v2: 224)")
    parser.add_argument("--spp", type=int, default=32, help="Mitsuba's samples per pixel")
    parser.add_argument("--renderers", nargs="+", default=["moderngl", "mitsuba"], help="moderngl and/or mitsuba")
    parser.add_argument("--workers", type=int, default=1, help="parallel render processes")
    parser.add_argument("--seed", type=int, default=0, help="everything rendered is a function of this seed")
    parser.add_argument("--doc", type=Path, default=None, help="write the plan / the figures into this card")
    parser.add_argument("--plan-only", action="store_true", help="write the plan into --doc and render nothing")
    parser.add_argument("--overwrite", action="store_true", help="allow writing into a non-empty OUT")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check(args: argparse.Namespace) -> None:
    from model.data.ood.plan import RENDERERS

    problems = []
    if args.objects < 2:
        problems.append("--objects must be >= 2 (one in each half)")
    if args.frames < 2:
        problems.append("--frames must be >= 2: a set needs two views")
    if not 32 <= args.size <= 4096:
        problems.append("--size must be in [32, 4096]")
    if args.spp < 1:
        problems.append("--spp must be >= 1")
    if args.workers < 1:
        problems.append("--workers must be >= 1")
    unknown = sorted(set(args.renderers) - set(RENDERERS))
    if unknown:
        problems.append(f"unknown --renderers {unknown}; choose from {list(RENDERERS)}")
    if args.doc is not None and not args.doc.is_file():
        problems.append(f"--doc {args.doc} is not a file")
    if args.plan_only:
        if args.doc is None:
            problems.append("--plan-only writes the plan into --doc: name it")
    elif args.out is None:
        problems.append("name OUT, the folder to render into")
    elif args.out.exists() and not args.out.is_dir():
        problems.append(f"{args.out} exists and is not a folder")
    elif args.out.is_dir() and any(args.out.iterdir()) and not args.overwrite:
        problems.append(f"{args.out} is not empty: pick a new folder or pass --overwrite")
    if problems:
        raise SystemExit("aden render-ood: " + "; ".join(problems))


def _init_worker(settings, spp: int) -> None:
    os.environ.setdefault("LP_NUM_THREADS", "1")  # one llvmpipe thread a process: one process a core is fastest
    global _worker
    from model.data.ood.render import OODWorker

    _worker = OODWorker(settings, spp)


def _run_job(job):
    return _worker(job)  # type: ignore[misc]


def _render(args: argparse.Namespace, jobs: list) -> tuple[list[dict], tuple, int]:
    from model.data.capture import SCENE_CAPTURE
    from model.data.synth import RenderSettings

    settings = RenderSettings(args.out, args.seed, args.frames, args.size, capture=SCENE_CAPTURE)
    workers = min(args.workers, len(jobs))
    start, cpu_start, load = time.perf_counter(), cpu_seconds(), os.getloadavg()[0]
    label = None if args.no_progress else "render-ood"
    results = run_jobs(jobs, _run_job, workers, _init_worker, (settings, args.spp), 1, label)
    timing = (time.perf_counter() - start, cpu_seconds() - cpu_start, (load, os.getloadavg()[0]))
    return results, timing, workers


def _write_set_list_names(out: Path, categories: set[str]) -> None:
    """Adds the halves under their own names ("select", "report") beside the splits that hold them."""
    from model.data.ood.plan import HALVES

    for cat in sorted(categories):
        path = out / cat / SET_LIST_DIR / FEWVIEW_DEV_SET_LIST
        lists = json.loads(path.read_text())
        lists.update({half: lists[split] for half, split in HALVES.items()})
        path.write_text(json.dumps(lists))


def run(args: argparse.Namespace) -> int:
    _check(args)
    from model.data.ood.card import FIGURES, PLAN, build_card, figures_markdown, plan_markdown, replace_section
    from model.data.ood.plan import plan_jobs, plan_scenes

    try:
        scenes = plan_scenes(args.seed, args.objects)
    except (ModuleNotFoundError, FileNotFoundError, ValueError) as exc:
        raise SystemExit(f"aden render-ood: {exc}") from exc
    if args.plan_only:
        replace_section(args.doc, PLAN, plan_markdown(scenes, args.seed))
        print(f"wrote the plan of {len(scenes)} scenes into {args.doc}")
        return 0
    jobs = plan_jobs(scenes, tuple(args.renderers))
    args.out.mkdir(parents=True, exist_ok=True)
    results, (seconds, cpu, load), workers = _render(args, jobs)
    from model.data.ood.card import write_card
    from model.data.render_cli import _write_annotations

    _write_annotations(args.out, results)
    _write_set_list_names(args.out, {r["category"] for r in results})
    card = build_card(args, scenes, results, seconds, cpu, workers, load)
    write_card(args.out, card)
    if args.doc is not None:
        replace_section(args.doc, FIGURES, figures_markdown(card))
    counts = f"{card['num_sequences']} sequences, {card['num_frames']} frames"
    print(f"wrote {counts} to {args.out} in {card['render']['seconds']} s")
    return 0
