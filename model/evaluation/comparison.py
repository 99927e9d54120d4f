"""The methods side by side: ADen, its baselines and ablations, each an `aden evaluate` JSON of its own.

A run is named by what produced it: the training objective and negatives stored in its checkpoint, and
the hypotheses it scored (all generated, a subset, or a grid). Accuracies are averaged over the set sizes
N the run evaluated, as one number per split; the paper's bar is checked on these numbers by `bar_checks`.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from model.evaluation.pooled import class_figure
from model.portable_paths import resolved

SPLITS = ("seen", "unseen")


def method_name(results: dict) -> str:
    meta = results.get("meta", {})
    precision = meta.get("precision", "fp32")
    suffix = "" if precision == "fp32" else f", {precision}"
    loss = _loss_config(meta.get("checkpoint", ""))
    # Spatially pooled backbone features (the ModelConfig.pooling ablation) are named; the paper's mean is not.
    pooling = ", spatial pooling" if loss.get("pooling") == "spatial" else ""
    return _method_name(meta, loss) + pooling + suffix


def _method_name(meta: dict, loss: dict) -> str:
    hypotheses = meta.get("hypotheses", "generator")
    objective = loss.get("objective", "aden")
    if objective == "regression":
        return "pose regression"
    if hypotheses.startswith("grid:"):
        return f"grid {int(hypotheses.split(':')[1]):,} ({_negatives(loss)} negatives)"
    count = hypotheses.split(":")[1] if ":" in hypotheses else loss.get("num_hypotheses", "")
    ranking = f"{meta.get('ranking', 'discriminator')} ranking"
    if meta.get("candidates"):  # MM's density evaluated at the discriminator's top K only
        ranking += f" at {meta['candidates']} candidates"
    if objective != "aden":  # the likelihood objectives train no discriminator on negatives
        return f"{objective.upper()} objective M={count} ({ranking})"
    topk = loss.get("generator_topk", 1)
    generator = "" if topk == 1 else f"generator loss on {'all' if topk is None else f'top-{topk}'}, "
    return f"ADen M={count} ({generator}{_negatives(loss)} negatives, {ranking})"


def _negatives(loss: dict) -> str:
    negatives = loss.get("negatives", "?")
    return f"random {loss.get('num_random_negatives', 500):,}" if negatives == "random" else negatives


def _loss_config(checkpoint: str) -> dict:
    """The checkpoint's LossConfig, plus the two ModelConfig fields a method's name needs."""
    if not resolved(checkpoint).is_file():
        return {}
    from model.checkpoint import read_metadata  # here, not at the top: perf-report imports this module without torch

    meta = read_metadata(resolved(checkpoint))
    loss = json.loads(meta.get("loss_config", "{}"))
    config = json.loads(meta.get("config", "{}"))
    loss["num_hypotheses"] = config.get("num_hypotheses")
    loss["pooling"] = config.get("pooling", "mean")
    return loss


def fine_tuned_from(results: dict) -> tuple[str, int] | None:
    """(the --init checkpoint, steps) of a run fine-tuned from another model and scored on its own
    hypotheses: the training ablations. None for a model trained from ImageNet, or a grid evaluation."""
    meta = results.get("meta", {})
    checkpoint = meta.get("checkpoint", "")
    if meta.get("hypotheses", "generator").startswith("grid:") or not resolved(checkpoint).is_file():
        return None
    from model.checkpoint import read_metadata

    stored = read_metadata(resolved(checkpoint))
    if "phase" in stored:  # a long run's checkpoint (scripts/learn_e2e.py): its --init is the run's own last point
        return None
    recipe = stored.get("recipe", "")
    try:
        command = json.loads(recipe).get("command", "")
    except (ValueError, AttributeError):  # a recipe stored as the bare command
        command = recipe
    words = command.split()
    if "--init" not in words:
        return None
    return words[words.index("--init") + 1], int(stored.get("train_steps", 0))


def _row_cells(results: dict) -> list[str]:
    cells = []
    for split in SPLITS:
        for metric in ("rot_acc@5", "rot_acc@15"):
            value = mean_over_n(results, split, metric)
            cells.append("-" if value is None else f"{value:.1f}")
    return cells


def _class_cells(results: dict) -> list[str]:
    if not results.get("symmetry"):
        return ["-", "-"]
    well_posed = class_figure(results, "well-posed")
    symmetric = class_figure(results, "symmetric", "sym_rot_acc@15")
    prior = class_figure(results, "symmetric", "prior_sym_rot_acc@15")
    cells = ["-" if well_posed is None else f"{well_posed:.1f}"]
    return cells + ["-" if symmetric is None or prior is None else f"{symmetric:.1f} ({prior:.1f})"]


def ablation_table(runs: list[dict]) -> list[str]:
    """The fine-tuned runs (training ablations), each named by what its loss changes."""
    lines = [
        "| method | fine-tuned from | steps | seen Acc@5 | seen Acc@15 | unseen Acc@5 | unseen Acc@15 | subset |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for results in runs:
        origin = fine_tuned_from(results)
        if origin is not None:
            cells = " | ".join(_row_cells(results))
            lines.append(
                f"| {method_name(results)} | `{origin[0]}` | {origin[1]} | {cells} | {subset_label(results)} |"
            )
    return lines


def mean_over_n(results: dict, split: str, metric: str) -> float | None:
    table = results.get(split)
    if not table:
        return None
    values = [row[metric] for row in table.values()]
    return sum(values) / len(values)


def comparison_table(runs: list[dict]) -> list[str]:
    """One row a method. Where the data labels symmetry (data v2), the well-posed objects' Acc@15 and the symmetric
    objects' symmetry-aware Acc@15 (the identity prior's in brackets), seen and unseen categories pooled."""
    header = "| method | head ms / set | seen Acc@5 | seen Acc@15 | unseen Acc@5 | unseen Acc@15 | "
    header += "well-posed Acc@15 | symmetric, symmetry-aware Acc@15 (prior) | subset |"
    lines = [header, "|---" * 9 + "|"]
    for results in runs:
        if fine_tuned_from(results) is not None:
            continue  # in ablation_table
        cells = _row_cells(results) + _class_cells(results)
        subset = subset_label(results)
        head_ms = results.get("head_ms_per_set")
        head = "-" if head_ms is None else f"{head_ms:.1f}"
        lines.append(f"| {method_name(results)} | {head} | " + " | ".join(cells) + f" | {subset} |")
    return lines


def bar_checks(runs: list[dict]) -> list[str]:
    """The issue's bar, stated as met or not from the numbers (never typed in).

    The shipped model is the first run: its checkpoint, ranking and candidates, with all its hypotheses. It is
    compared with each baseline run on the same test sets (the same split, `max_sequences` and orders).
    """
    served = _served(runs[0])

    def same_sets(a: dict, b: dict) -> bool:
        return scored_sets(a) == scored_sets(b) and split_of(a) == split_of(b) and box_mode(a) == box_mode(b)

    def shipped_on(other: dict) -> dict | None:
        return next((r for r in runs if same_sets(r, other) and _served(r) == served), None)

    lines = []
    baselines = {
        "pose regression": lambda r: (
            method_name(r) == "pose regression" or method_name(r).startswith("pose regression,")
        ),
        "the 500-rotation grid": lambda r: method_name(r).startswith("grid 500 "),
    }
    for label, predicate in baselines.items():
        # A run of one symmetry class is compared in its table row, symmetry-aware; the bar's plain metrics are not.
        others = [r for r in runs if predicate(r) and scored_sets(r)[2] is None]
        for other in others or [None]:
            aden = None if other is None else shipped_on(other)
            where = "" if other is None or split_of(other) == "test" else f" on {split_label(other)}"
            if aden is None:
                lines.append(f"- ADen against {label}{where}: not evaluated on the same test sequences.")
                continue
            for split in SPLITS:
                for metric in ("rot_acc@5", "rot_acc@15"):
                    mine, theirs = mean_over_n(aden, split, metric), mean_over_n(other, split, metric)
                    if mine is None or theirs is None:
                        continue
                    verdict = "met" if mine > theirs else "NOT met"
                    boxes = BOX_LABELS[box_mode(other)]  # both runs': same_sets
                    lines.append(
                        f"- ADen beats {label}{where}, {split} {metric}, {boxes}: {mine:.1f} vs {theirs:.1f}: "
                        f"{verdict}."
                    )
    grid_50k = next((r for r in runs if method_name(r).startswith("grid 50,000 ")), None)
    aden = None if grid_50k is None else shipped_on(grid_50k)
    if grid_50k is None or aden is None:
        lines.append("- ADen (500 hypotheses) against the 50k grid at Acc@5: not evaluated on the same sequences.")
    else:
        for split in SPLITS:
            mine, theirs = mean_over_n(aden, split, "rot_acc@5"), mean_over_n(grid_50k, split, "rot_acc@5")
            if mine is None or theirs is None:
                continue
            verdict = "met" if mine >= theirs else "NOT met"
            boxes = BOX_LABELS[box_mode(grid_50k)]
            lines.append(
                f"- ADen (500) matches or beats the 50k grid, {split} Acc@5, {boxes}: {mine:.1f} vs {theirs:.1f}: "
                f"{verdict}."
            )
    return lines


def _served(results: dict) -> tuple:
    """What a run served: its checkpoint and ranking, over all the generator's hypotheses."""
    meta = results.get("meta", {})
    hypotheses = meta.get("hypotheses", "generator")
    return meta.get("checkpoint"), meta.get("ranking", "discriminator"), meta.get("candidates"), hypotheses


def scored_sets(results: dict) -> tuple[int | None, int, str | None]:
    """Which test sets a run scored: its first `max_sequences` per category (of one symmetry class, where it kept
    one), in `orders` orders each."""
    meta = results.get("meta", {})
    # Runs before `orders` was recorded used 5.
    return meta.get("max_sequences"), meta.get("orders", 5), meta.get("symmetry_class")


def split_of(results: dict) -> str:
    """The test split a run scored: "test" (held-out objects; every run before data v2) or "test_seen"."""
    return results.get("meta", {}).get("split", "test")


def split_label(results: dict) -> str:
    return "held-out objects" if split_of(results) == "test" else "new sequences of training objects"


BOX_LABELS = {"mask": "mask boxes", "jitter": "sloppy boxes", "none": "photos only"}


def box_mode(results: dict) -> str:
    """What a run's crops were drawn around (`aden evaluate --boxes`): runs before the flag all used the mask box."""
    return results.get("meta", {}).get("boxes") or "mask"


# The sentence a page in docs/ writes beside figures of one box mode (issue 43: every accuracy figure names the box
# mode that produced it; benchmark.md's photos-only section is what a user who sends no box gets).
BOX_NOTES = {
    "mask": "Crops at the objects' mask boxes (`aden evaluate --boxes mask`, the paper's protocol); what a user who "
    "sends photos alone gets is in [benchmark.md](benchmark.md#photos-as-users-send-them)'s photos-only section.",
    "jitter": "Crops at sloppy boxes (each mask box jittered as a user's tap would be: `aden evaluate --boxes "
    "jitter`); what a user who sends photos alone gets is in [benchmark.md](benchmark.md#photos-as-users-send-them)'s "
    "photos-only section.",
    "none": "Photos alone, as a user sends them (`aden evaluate --boxes none`): the service's box finder finds the "
    "object and the crop is drawn around its box.",
}


def shared_box_mode(runs: list[dict]) -> str:
    """The box mode of runs a page compares figure by figure; runs of different modes are not comparable so."""
    modes = sorted({box_mode(results) for results in runs})
    if len(modes) != 1:
        raise ValueError(f"runs of different box modes ({', '.join(modes)}): their figures cannot share a table")
    return modes[0]


def box_note(runs: list[dict]) -> str:
    """BOX_NOTES' sentence for runs of one box mode."""
    return BOX_NOTES[shared_box_mode(runs)]


def subset_label(results: dict) -> str:
    return f"{_sets_label(results)}; {BOX_LABELS[box_mode(results)]}"


def _sets_label(results: dict) -> str:
    limit, orders, symmetry_class = scored_sets(results)
    label = "all test sequences" if limit is None else f"first {limit} per category"
    if symmetry_class is not None:
        label = f"{symmetry_class} objects' sequences only, {label.replace('test sequences', 'of them')}"
    label = label if orders == 5 else f"{label}, {orders} order{'s' if orders > 1 else ''}"
    return label if split_of(results) == "test" else f"{split_label(results)}: {label}"


def sample_efficiency_plot(runs: list[dict], path: Path) -> bool:
    """Acc@15 and head time against the number of scored hypotheses (the paper's sample-efficiency figure):
    the curves of `sample_efficiency_curves`, drawn to `path`; False (and no file) when none has two points."""
    curves = sample_efficiency_curves(runs)
    if not any(len(points) > 1 for points in curves.values()):  # a lone point is no curve
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (acc_axis, time_axis) = plt.subplots(1, 2, figsize=(10, 5.5))
    for label, points in sorted(curves.items()):
        counts = [p[0] for p in points]
        acc_axis.plot(counts, [p[1] for p in points], marker="o", label=label)
        time_axis.plot(counts, [p[2] for p in points], marker="o", label=label)
    for axis, ylabel in ((acc_axis, "seen Acc@15 (%), mean over N"), (time_axis, "head time per set (ms)")):
        axis.set_xscale("log")
        axis.set_xlabel("hypotheses scored per image")
        axis.set_ylabel(ylabel)
        axis.grid(True, alpha=0.3)
    time_axis.set_yscale("log")
    figure.legend(*acc_axis.get_legend_handles_labels(), loc="lower center", ncol=2, fontsize=8)
    figure.tight_layout(rect=(0, 0.2, 1, 1))  # the shared legend below both panels
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return True


def sample_efficiency_curves(runs: list[dict]) -> dict[str, list[tuple[int, float, float]]]:
    """Label -> sorted (hypotheses, seen Acc@15, head ms per set) points.

    ADen's curve is the first run's model with the discriminator's ranking; the grid's, every grid run. Runs on
    different test sets (subset_label) make separate curves: their accuracies are not comparable.
    """
    curves: dict[str, list[tuple[int, float, float]]] = defaultdict(list)
    shipped = runs[0].get("meta", {}).get("checkpoint")
    shipped_m = _loss_config(shipped or "").get("num_hypotheses")
    for results in runs:
        meta = results.get("meta", {})
        hypotheses = meta.get("hypotheses", "generator")
        regression = method_name(results).startswith("pose regression")  # one hypothesis: no curve to draw
        if regression or meta.get("ranking", "discriminator") != "discriminator":
            continue
        own_model = ""
        if not hypotheses.startswith("grid:") and meta.get("checkpoint") != shipped:
            # The ADen curve is the first run's model, its hypotheses subsampled; other models are drawn only
            # where they have another M (the range beyond the shipped M), as points of their own.
            if _loss_config(meta.get("checkpoint", "")).get("num_hypotheses") == shipped_m:
                continue
            own_model = f" {Path(meta['checkpoint']).parent.name}"
        accuracy = mean_over_n(results, "seen", "rot_acc@15")
        if accuracy is None:
            continue
        if hypotheses.startswith("grid:"):
            curves[f"grid (super-Fibonacci), {subset_label(results)}"].append(
                (int(hypotheses[5:]), accuracy, results["head_ms_per_set"])
            )
        else:
            count = (
                int(hypotheses.split(":")[1])
                if ":" in hypotheses
                else _loss_config(results["meta"]["checkpoint"])["num_hypotheses"]
            )
            label = f"ADen{own_model} (generated), {subset_label(results)}"
            curves[label].append((count, accuracy, results["head_ms_per_set"]))
    return {label: sorted(points) for label, points in curves.items()}
