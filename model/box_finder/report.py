"""docs/boxes.md from measured runs: the finder's training, its cost beside the served forward, and `aden evaluate`
under each box mode (the photos alone as users send them, the mask box of the paper's protocol, a sloppy box)."""

from __future__ import annotations

import json
from pathlib import Path

from model.evaluation.pooled import class_figure, class_table, pooled_over_n


def _pct(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f} %"


def _num(value: float | None, digits: int = 3) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _calibrated(results: dict) -> dict:
    calibration = results.get("calibration", {})
    entry = calibration.get("calibrated") or calibration.get("raw") or {}
    return entry.get("top1", {})


def evaluation_row(label: str, results: dict) -> str:
    """One row: the box mode, Acc@15 over every pair, well-posed (both groups, seen, unseen), the box IoU, the
    confidence's ECE, mean and AUROC."""
    seen = pooled_over_n([class_table(results, "seen", "well-posed")])
    unseen = pooled_over_n([class_table(results, "unseen", "well-posed")])
    every = pooled_over_n([class_table(results, g, c) for g in ("seen", "unseen") for c in ("well-posed", "symmetric")])
    boxes, top1 = results.get("boxes", {}), _calibrated(results)
    well_posed = class_figure(results, "well-posed")
    return (
        f"| {label} | {_pct(every)} | **{_pct(well_posed)}** | {_pct(seen)} | {_pct(unseen)} | "
        f"{_num(boxes.get('iou_mean'))} | {_num(top1.get('ece'))} | {_num(top1.get('mean_confidence'))} | "
        f"{_num(top1.get('accuracy'))} | {_num(top1.get('auroc'))} |"
    )


README_START = "<!-- boxes: written by aden box-finder report -->"
README_END = "<!-- /boxes -->"


def _run_with(runs: dict[str, dict], boxes: str, finder: bool, data: str | None = None) -> dict | None:
    """The first run of that box mode (with or without the finder), on `data` where given."""
    for results in runs.values():
        meta = results.get("meta", {})
        same_data = data is None or meta.get("data") == data
        if meta.get("boxes") == boxes and bool(meta.get("box_finder")) == finder and same_data:
            return results
    return None


def _ood_clause(runs: dict[str, dict], in_domain: str) -> str:
    """ ", and X against Y % on <other data>" for a pair of runs on another root than data v2's, or ""."""
    others = {r["meta"].get("data") for r in runs.values()} - {in_domain}
    for data in sorted(d for d in others if d):
        found, mask = _run_with(runs, "none", True, data), _run_with(runs, "mask", False, data)
        if found is not None and mask is not None:
            return (
                f"; on the out-of-domain validation ({data}, its report half) {_pct(class_figure(found, 'well-posed'))}"
                f" against {_pct(class_figure(mask, 'well-posed'))}"
            )
    return ""


def readme_line(runs: dict[str, dict]) -> str:
    """The README's line on photos sent alone: the found box's well-posed Acc@15 and confidence, the mask box's
    Acc@15 beside them."""
    found = _run_with(runs, "none", True)
    mask = None if found is None else _run_with(runs, "mask", False, found["meta"].get("data"))
    if found is None or mask is None:
        raise ValueError("the README line needs a `--boxes none` run with the finder and a `--boxes mask` run")
    top1 = _calibrated(found)
    return (
        "- **Photos as users send them (no box):** the service finds the object first; on data v2's held-out objects "
        f"(well-posed, a sample of {found['meta'].get('max_sequences') or 'all'} sequences a category) the top-1 is "
        f"within 15 degrees for {_pct(class_figure(found, 'well-posed'))} of pairs, against "
        f"{_pct(class_figure(mask, 'well-posed'))} when the crop is drawn around the object's mask box (the paper's "
        f"protocol, and every other figure here){_ood_clause(runs, found['meta'].get('data'))}; the found boxes' "
        "mean IoU with the mask box is "
        f"{_num(found.get('boxes', {}).get('iou_mean'), 2)}, and `confidence` there has ECE "
        f"{_num(top1.get('ece'), 2)}, AUROC {_num(top1.get('auroc'), 2)} ([boxes](docs/boxes.md))."
    )


def update_readme(readme: Path, runs: dict[str, dict]) -> None:
    """Replace the text between README_START and README_END with readme_line (the markers must be there)."""
    text = readme.read_text()
    start, end = text.find(README_START), text.find(README_END)
    if start < 0 or end < start:
        raise ValueError(f"{readme} has no {README_START} ... {README_END} block")
    readme.write_text(text[: start + len(README_START)] + "\n" + readme_line(runs) + "\n" + text[end:])


def int8_lines(int8: dict) -> list[str]:
    iou, ms = int8["val_iou_mean"], int8["ms_per_photo_median"]
    return [
        "## In int8",
        "",
        f"`{int8['command']}` ({int8['hardware']}): ONNX Runtime's static quantization (QDQ, per-channel weights), "
        f"calibrated on {int8['calibration_photos']} photos of the training split. On val's {int8['val_photos']} "
        f"photos: mean IoU {iou['int8']:.4f} against fp32's {iou['fp32']:.4f}; {ms['int8']:.3f} ms a photo against "
        f"{ms['fp32']:.3f} (one thread, medians, alternating). The service serves it where it was made from the "
        "weights beside it.",
        "",
    ]


def sets_lines(sets: dict) -> list[str]:
    rule, alone, together = sets["rule"], sets["per_photo"], sets["consensus"]
    return [
        "## Using the set (tried, did not help)",
        "",
        f"`{sets['command']}`: where a photo's box was over {rule['outlier']} times its set's median size (a prop "
        "merged with the object), the threshold raised until it was at most "
        f"{rule['settled']} times; on {sets['photos']} photos of {sets['sequences']} whole {sets['split']} "
        f"sequences it changed {sets['changed']} boxes, mean IoU {alone['iou_mean']:.4f} -> "
        f"{together['iou_mean']:.4f}, share below 0.5 {100 * alone['share_below_0.5']:.1f} -> "
        f"{100 * together['share_below_0.5']:.1f} %. The service keeps each photo's own box.",
        "",
    ]


def point_figures(results: dict) -> dict:
    """An evaluation's headline figures: well-posed Acc@15 (mean over N), box IoU, the confidence's ECE and AUROC,
    and the command that made it."""
    top1 = _calibrated(results)
    return {
        "well_posed": class_figure(results, "well-posed"),
        "iou": results.get("boxes", {}).get("iou_mean"),
        "ece": top1.get("ece"),
        "auroc": top1.get("auroc"),
        "boxes": results.get("meta", {}).get("boxes"),
        "command": results.get("meta", {}).get("command"),
    }


def finetune_lines(finetune: dict) -> list[str]:
    chosen = finetune["chosen"]
    lines = [
        "## Trained for sloppy boxes",
        "",
        "The shipped model fine-tuned on crops around sloppy boxes (`aden train --crop-jitter sloppy`: each side up "
        "to 20 % off, the centre up to 10 %, as `--boxes jitter` draws them), in chunks by `scripts/finetune_sloppy.sh`"
        "; each chunk's checkpoint scored photos only on the val sample of held-out objects (step 0: the shipped "
        f"model), the run and step chosen there: **`{chosen['run']}`, step {chosen['step']}**"
        + (" (the shipped model: the fine-tune did not help)" if chosen["step"] == 0 else "")
        + ". Written by `scripts/finetune_sloppy_report.py`.",
        "",
        "| run | learning rate | step | well-posed Acc@15, photos only (val) | IoU | ECE | AUROC |",
        "|---|---|---|---|---|---|---|",
    ]
    for run in finetune["runs"]:
        lines += [
            f"| `{run['run']}` | {run['lr'] or '-'} | {p['step']} | {_pct(p['well_posed'])} | {_num(p['iou'])} | "
            f"{_num(p['ece'])} | {_num(p['auroc'])} |"
            for p in run["points"]
        ]
    command = finetune["runs"][-1]["points"][-1]["command"]
    return [*lines, "", f"Scored by: `{command}` (the checkpoint's path for each step).", ""]


EXTRA_SECTIONS = {"int8": int8_lines, "sets": sets_lines, "finetune": finetune_lines}


def write_report(
    training: Path,
    bench: Path,
    evaluations: dict[str, Path],
    out: Path,
    readme: Path | None = None,
    extras: dict[str, Path] | None = None,
) -> None:
    """`extras`: "int8" (aden box-finder quantize --json) and "sets" (aden box-finder sets --json), where run."""
    trained = json.loads(training.read_text())
    timed = json.loads(bench.read_text())
    runs = {label: json.loads(path.read_text()) for label, path in evaluations.items()}
    validation, recipe = trained["validation"], trained["recipe"]
    lines = [
        "# Photos as users send them: the box finder",
        "",
        "Written by `aden box-finder report` from measured runs; do not edit by hand.",
        "",
        "Users send photos, not boxes. The pose model was trained on crops around the object's mask box, so a photo "
        "sent alone is first searched for the object: the box finder (`model/box_finder/`) runs on the whole photo "
        "squashed to 96 x 96 px (MobileNetV2's first seven blocks, ImageNet weights, blocks 0-3 frozen, and a small "
        "decoder), predicts the object's mask at stride 4, and the box of its most probable piece is the box the "
        "crop is drawn around (a square 1.15 times its longer side, as for a mask box). A box the client sends "
        "still wins; every answer says which box was used and where it came from (`box`, `box_source`).",
        "",
        "## Training",
        "",
        f"`{recipe['command']}` ({recipe['hardware']}, {recipe['date']}): {validation['train_photos']} photos of "
        f"the training split, augmented (zoom, aspect, shift, mirror; colour, contrast, gamma, blur, noise; a "
        "quarter of them on procedural backdrops), masks from the renders. The threshold is chosen on the val "
        f"split's {validation['val_photos']} photos (one a sequence): {validation['threshold']:.1f}.",
        "",
        "| val IoU with the mask box | mean | median | share >= 0.5 | share >= 0.75 |",
        "|---|---|---|---|---|",
        f"| at the chosen threshold | {validation['val_iou_mean']:.3f} | {validation['val_iou_median']:.3f} | "
        f"{100 * validation['val_share_iou_0.5']:.1f} % | {100 * validation['val_share_iou_0.75']:.1f} % |",
        "",
        "Mean val IoU by threshold: "
        + ", ".join(f"{t}: {v:.3f}" for t, v in validation["val_iou_by_threshold"].items())
        + ".",
        "",
        "## What each box mode is worth",
        "",
        "`aden evaluate` on data v2's test split and on the out-of-domain validation's report half "
        "([ood_val.md](ood_val.md): another renderer, held-out objects, other backdrops; there the seen categories "
        "are its cells of training objects, the unseen ones its cells of held-out objects). Acc@15 of the top-1 "
        "relative rotation, averaged over N = 2..8 (each "
        "N pooled over its sets); well-posed objects are those whose relative azimuth can be seen. IoU: the box the "
        "crop was drawn around against the mask box, per frame. Confidence: each answer's `mass_within_15deg` at "
        "the temperature the service gives its boxes (photos alone: the one fitted on the finder's crops, "
        "model/weights/aden_cpu.photos.json; boxes sent: the checkpoint's), for \"the top-1 is within 15 "
        'degrees": ECE, its mean, the accuracy it should match, and AUROC (right told from wrong).',
        "",
        "| boxes | Acc@15, all pairs | well-posed | well-posed, seen categories | well-posed, unseen categories | "
        "IoU | ECE | mean confidence | accuracy | AUROC |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *(evaluation_row(label, results) for label, results in runs.items()),
        "",
        "Commands:",
        "",
        *(
            f"- {label}: `{results['meta']['command']}` ({results['meta']['hardware']})"
            for label, results in runs.items()
        ),
        "",
        *(line for name, path in (extras or {}).items() for line in EXTRA_SECTIONS[name](json.loads(path.read_text()))),
        "## What it costs",
        "",
        f"`{timed['command']}` ({timed['hardware']}): {timed['photos']} JPEGs of "
        f"{timed['photo_size'][0]} x {timed['photo_size'][1]} px prepared as the service prepares them (its "
        f"{timed['decode_threads']} decode threads), sent without boxes (each decoded at the resolution a small "
        f"object's crop needs, the finder on it: {timed['finder_runtime']} {timed['finder_precision']} on one "
        f"thread): {timed['prepare_ms_median']['found']:.2f} ms, and with the boxes found: "
        f"{timed['prepare_ms_median']['sent']:.2f} ms, against the served forward for their nine crops "
        f"({timed['model_runtime']}, {timed['model_precision']}, {timed['torch_threads']} threads), alternating, "
        f"medians of {timed['rounds']} rounds: the finder adds **{timed['finder_ms_median']:.2f} ms against "
        f"{timed['forward_ms_median']:.1f} ms, {100 * timed['finder_share_of_forward']:.1f} % of the forward** (the "
        "goal: at most 10 %). "
        f"Served by `aden serve` on loopback ({timed['served']['rounds']} rounds, the nine sent without boxes and "
        "with the boxes found, alternating), it adds "
        f"**{timed['served']['finder_added_preprocess_ms']:.1f} ms to the server's preprocess_seconds, "
        f"{100 * timed['served']['finder_added_share_of_inference']:.1f} % of its inference_seconds** "
        f"({timed['served']['ms_median']['sent']['inference']:.1f} ms).",
        "",
    ]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    if readme is not None:
        update_readme(readme, runs)


def benchmark_section(pairs: dict[str, tuple[dict, dict]]) -> str:
    """docs/benchmark.md's first section: per test split, the shipped model on photos alone beside the same sets
    cropped at the mask box (`pairs`: split label -> (photos-only run, mask-box run))."""
    lines = [
        "## Photos as users send them",
        "",
        "Written by `aden box-finder benchmark-section` from `aden evaluate` runs; every other table on this page "
        "crops at the object's mask box (the paper's protocol). Photos only: no box sent, the service's own path "
        "(its box finder, then the crop). Top-1 Acc@15 (%), the mean over N = 2..8 of each N pooled over a class's "
        "sets; IoU of the crop's box with the mask box, per frame; confidence (`mass_within_15deg` of the top-1 at "
        "the temperature the service gives its boxes: photos alone the one fitted on the finder's crops, mask boxes "
        'the checkpoint\'s) for "top-1 within 15 degrees": ECE and AUROC.',
        "",
        "| test split | boxes | well-posed | well-posed, seen categories | well-posed, unseen categories | "
        "symmetric, symmetry-aware | IoU | ECE | AUROC |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    commands = []
    for split, runs in pairs.items():
        for label, results in zip(("photos only", "mask box"), runs, strict=True):
            seen = pooled_over_n([class_table(results, "seen", "well-posed")])
            unseen = pooled_over_n([class_table(results, "unseen", "well-posed")])
            symmetric = class_figure(results, "symmetric", "sym_rot_acc@15")
            top1 = _calibrated(results)
            iou = results.get("boxes", {}).get("iou_mean", 1.0 if label == "mask box" else None)
            lines.append(
                f"| {split} | {label} | **{_pct(class_figure(results, 'well-posed'))}** | {_pct(seen)} | "
                f"{_pct(unseen)} | {_pct(symmetric)} | {_num(iou)} | {_num(top1.get('ece'))} | "
                f"{_num(top1.get('auroc'))} |"
            )
            commands.append(f"- `{results['meta']['command']}` ({results['meta']['hardware']})")
    return "\n".join([*lines, "", "Commands:", "", *commands, "", "Finder, box modes and costs: [boxes.md](boxes.md)."])
