"""Markdown tables shaped like the paper's, written from `aden evaluate` JSON (never by hand)."""

from __future__ import annotations

from model.calibration import ECE_BINS
from model.portable_paths import portable


def _row(label: str, values: list[float]) -> str:
    return f"| {label} | " + " | ".join(f"{v:.1f}" for v in values) + " |"


def markdown_table(results: dict) -> str:
    lines = []
    for split in ("seen", "unseen"):
        if split not in results:
            continue
        table = results[split]
        ns = sorted(table, key=int)
        header = "| metric | " + " | ".join(f"N={n}" for n in ns) + " |"
        lines += [f"### {split} categories ({table[ns[0]]['categories']})", "", header, "|---" * (len(ns) + 1) + "|"]
        metrics = ["rot_acc@5", "rot_acc@10", "rot_acc@15", "rot_acc@30", "cc_acc@0.1", "cc_acc@0.2"]
        metrics += [k for k in table[ns[0]] if k.startswith("top") and k.endswith(("@5", "@15"))]
        for metric in metrics:
            lines.append(_row(metric, [table[n][metric] for n in ns]))
        lines.append("")
    lines += _symmetry_tables(results.get("symmetry", {}))
    lines += boxes_lines(results.get("boxes", {}))
    if results.get("calibration"):
        lines += [f"### Calibration ({ECE_BINS}-bin ECE, correct = within 15° of the truth)", ""]
        lines += [*calibration_table(results["calibration"]), ""]
    meta = results.get("meta")
    if meta:
        lines.append(f"Command: `{meta['command']}`; {meta['hardware']}; torch {meta['torch']}; {meta['date']}.")
    return "\n".join(lines) + "\n"


BOX_MODES = {"none": "photos only (the service's own crop)", "mask": "the mask box", "jitter": "a sloppy box"}


def boxes_lines(boxes: dict) -> list[str]:
    """What the crops were drawn around (`aden evaluate --boxes`) and, per frame, that box's IoU with the mask box."""
    if not boxes.get("mode"):
        return []
    line = f"Crops drawn around: {BOX_MODES.get(boxes['mode'], boxes['mode'])}"
    if "iou_mean" in boxes:
        line += (
            f"; IoU with the mask box over {boxes['frames']} frames: mean {boxes['iou_mean']:.3f}, median "
            f"{boxes['iou_median']:.3f}, {100 * boxes['iou_at_least_0.5']:.1f} % at least 0.5, "
            f"{100 * boxes['iou_at_least_0.75']:.1f} % at least 0.75"
        )
    return [line + ".", ""]


def calibration_table(calibration: dict) -> list[str]:
    """One row per temperature of an evaluation's "calibration" record: ECE, mean confidence and accuracy of the
    top-1 (confidence: mass_within_15deg) and of the top mode (its probability)."""
    lines = [
        "| probabilities | T | images | top-1 ECE | top-1 mean confidence | top-1 accuracy | top-1 AUROC "
        "| top mode ECE | top mode mean probability | top mode accuracy |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, entry in calibration.items():
        top1, mode = entry["top1"], entry["mode"]
        area = "-" if top1.get("auroc") is None else f"{top1['auroc']:.3f}"
        lines.append(
            f"| {label} | {entry['temperature']:.4g} | {entry['images']} | {top1['ece']:.3f} | "
            f"{top1['mean_confidence']:.3f} | {top1['accuracy']:.3f} | {area} | {mode['ece']:.3f} | "
            f"{mode['mean_confidence']:.3f} | {mode['accuracy']:.3f} |"
        )
    return lines


def _symmetry_tables(by_split: dict) -> list[str]:
    """Well-posed objects apart from symmetric ones: plain and symmetry-aware Acc@15, and the prior's, per N."""
    lines = []
    for split, classes in by_split.items():
        for cls, table in sorted(classes.items()):
            ns = sorted(table, key=int)
            if not ns or "sym_rot_acc@15" not in table[ns[0]]:
                continue
            sets = sum(table[n]["sets"] for n in ns)
            header = "| metric | " + " | ".join(f"N={n}" for n in ns) + " |"
            lines += [f"### {split} categories, {cls} objects ({sets} sets, pairs pooled)", "", header]
            lines.append("|---" * (len(ns) + 1) + "|")
            for metric in ("rot_acc@15", "sym_rot_acc@15", "prior_rot_acc@15", "prior_sym_rot_acc@15"):
                lines.append(_row(metric, [table[n][metric] for n in ns]))
            lines.append("")
    return lines


def _run_section(results: dict) -> list[str]:
    from model.evaluation.comparison import box_mode

    meta = results.get("meta", {})
    tables = {k: v for k, v in results.items() if k != "meta"}
    tables.setdefault("boxes", {"mode": box_mode(results)})  # runs before --boxes record none: the mask box
    lines = [
        f"## {meta.get('model', '?')} preset, ranking by {meta.get('ranking', '?')}",
        "",
        f"Evaluation: `{meta.get('command', '?')}` on {meta.get('hardware', '?')}, torch {meta.get('torch', '?')}, "
        f"{meta.get('date', '?')} ({meta.get('seconds', '?')} s).",
        "",
        markdown_table(tables).rsplit("Command:", 1)[0],
    ]
    per_category = results.get("per_category", {})
    if per_category:
        n_ref = sorted({int(n) for rows in per_category.values() for n in rows})
        n_show = str(n_ref[len(n_ref) // 2])
        lines += [
            f"### Per category, N = {n_show}",
            "",
            "| category | sets | Acc@5 | Acc@15 | CC@0.2 | top5 Acc@15 |",
            "|---|---|---|---|---|---|",
        ]
        for category, rows in sorted(per_category.items()):
            row = rows.get(n_show) or rows.get(int(n_show))
            keys = ("rot_acc@5", "rot_acc@15", "cc_acc@0.2", "top5_acc@15")
            values = " | ".join(f"{row[k]:.1f}" for k in keys if k in row)
            lines.append(f"| {category} | {row['sets']} | {values} |")
        lines.append("")
    return lines


def benchmark_markdown(
    runs: list[dict], checkpoint_meta: dict[str, str], dataset_card: str | None, plot: str | None = None
) -> str:
    """docs/benchmark.md: the methods compared, the bar checked, then the full tables of each complete run.

    The first run is the shipped model's; `plot` is the sample-efficiency PNG's path relative to the page.
    """
    from model.evaluation.comparison import (
        bar_checks,
        comparison_table,
        fine_tuned_from,
        method_name,
        scored_sets,
        split_label,
        split_of,
    )

    checkpoint = runs[0].get("meta", {}).get("checkpoint", "?")
    lines = [
        "# Benchmark",
        "",
        "Written by `aden report` from the JSON of `aden evaluate`; do not edit by hand.",
        "",
        f"- Shipped model: `{checkpoint}`, trained {checkpoint_meta.get('train_steps', '?')} steps.",
        f"- Its training recipe: `{portable(checkpoint_meta.get('recipe', '?'))}`",
        *_training_line(checkpoint_meta),
        "- Protocol: every ordered pair of a set, fixed orders per sequence (how many: each run's subset), pooled "
        "per category, then averaged over categories; camera centres after a similarity alignment, as fractions of "
        "the scene scale.",
        "- `top5_acc@k` is not a protocol metric: the share of non-reference images whose true rotation (relative "
        "to image 1) lies within k degrees of one of its 5 highest-ranked hypotheses. On symmetric objects a "
        "top-1 answer must often pick the wrong one of several equally good modes; this shows whether the "
        "truth is among them.",
        "",
        "These are results on CO3D-like sets rendered from packaged meshes (below), not on CO3D: compare the "
        "shape of the results with the paper's tables, not the numbers.",
        "",
    ]
    if len(runs) > 1:
        lines += [
            "## Methods compared",
            "",
            "Accuracies are pairwise rotation accuracies averaged over the evaluated N; head time is the generator "
            "and discriminator (or the grid scoring) per set of the evaluation batches, on the evaluation machine: "
            "runs that shared the machine with other jobs time slower, so compare head costs with `aden bench` "
            "(docs/performance.md), which times them in one quiet run.",
            "",
            *comparison_table(runs),
            "",
            "Training runs behind each method:",
            "",
            *_recipes(runs),
            "",
            *_ablations(runs),
            "### The bar of issue 4",
            "",
            *bar_checks(runs),
            "",
            "Each verdict compares two means; it carries no error bar. Where every method sits near the share of "
            "pairs that the data's prior alone gets right, a difference of a point or so on a subset of test "
            "sequences is sampling noise, and a 'met' there is no evidence either way.",
            "",
        ]
    if plot:
        lines += ["## Sample efficiency", "", f"![accuracy and head time against hypotheses]({plot})", ""]
    for results in runs:  # full tables: the main methods on the shipped model's test sets (not the ablations)
        main = not fine_tuned_from(results) and scored_sets(results) == scored_sets(runs[0])
        if results.get("meta", {}).get("hypotheses", "generator") == "generator" and main:
            where = "" if split_of(results) == "test" else f", {split_label(results)}"
            lines += [f"## {method_name(results)}{where}", ""] + _run_section(results)[1:]
    if dataset_card:
        lines += ["## Data", "", dataset_card.replace("# ", "### ", 1)]
    return "\n".join(lines) + "\n"


def _training_line(checkpoint_meta: dict[str, str]) -> list[str]:
    if "train_hours" not in checkpoint_meta:
        return []
    hours = float(checkpoint_meta["train_hours"])
    phase = checkpoint_meta.get("phase", "?")
    return [f"- Trained {hours:.2f} h in all (its {phase} phase's steps above, after the phases before it)."]


def _ablations(runs: list[dict]) -> list[str]:
    """The training ablations' section, or nothing where no run is one."""
    from model.evaluation.comparison import ablation_table

    table = ablation_table(runs)
    if len(table) == 2:  # the header and its rule only
        return []
    return [
        "## Training ablations",
        "",
        "The paper's ablations of the training loss, each the shipped model fine-tuned with one setting changed "
        "(the step counts are in the table and the recipes above). The row with nothing changed is the control: "
        "what the same extra steps give with the paper's defaults.",
        "",
        *table,
        "",
    ]


def _recipes(runs: list[dict]) -> list[str]:
    from model.checkpoint import read_metadata

    lines, seen = [], set()
    for results in runs:
        checkpoint = results.get("meta", {}).get("checkpoint", "")
        if checkpoint in seen:
            continue
        seen.add(checkpoint)
        try:
            meta = read_metadata(checkpoint)
        except FileNotFoundError:
            lines.append(f"- `{checkpoint}`: checkpoint not found")
            continue
        lines.append(f"- `{checkpoint}` ({meta.get('train_steps', '?')} steps): `{portable(meta.get('recipe', '?'))}`")
    return lines
