"""docs/geometry.md: Acc@15 by the angle between the views for the model alone, the photos' matches alone and the
two together (issues 18 and 30), from an `aden evaluate --geometry on` run (its four answers on the same sets, by
backdrop) and, where given, the `--geometry off` and `only` runs on the same sequences.

    python -m model.reports.geometry --off runs/v2/geometry-off.json --only runs/v2/geometry-only.json \
        --on runs/v2/geometry-on.json --out docs/geometry.md
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from model.evaluation.comparison import box_note
from model.two_view.settings import GeometrySettings

# The matches never depend on a box: SIFT reads each photo whole (model/evaluation/geometry_eval.py).
MATCHES_WHOLE = "The matches read the whole photos, whatever the box."


def table(results: dict[str, dict], key: str, group: str, cls: str, title: str) -> tuple[list[str], list[str]]:
    """One table by angle bucket (results[mode][key][group][cls]) and the buckets where model + matches falls below
    the better of the two alone (by_gap) or more than 1 point below the model alone (by_gap_backdrop)."""
    buckets = results["off"][key][group][cls]
    lines = [
        f"**{title}**",
        "",
        "| angle between views | pairs | model alone | matches alone | model + matches |",
        "|---|---|---|---|---|",
    ]
    misses = []
    for bucket, row in buckets.items():
        acc = {m: results[m][key][group][cls][bucket]["rot_acc@15"] for m in ("off", "only", "on")}
        if key == "by_gap" and acc["on"] < max(acc["off"], acc["only"]):
            misses.append(f"{title}, {bucket} deg: {acc['on']:.1f} < {max(acc['off'], acc['only']):.1f}")
        if key == "by_gap_backdrop" and acc["on"] < acc["off"] - 1.0:
            misses.append(f"{title}, {bucket} deg: {acc['on']:.1f} < {acc['off']:.1f} - 1")
        cells = [f"{acc[m]:.1f}" for m in ("off", "only", "on")]
        lines.append(f"| {bucket} deg | {row['pairs']} | " + " | ".join(cells) + " |")
    return lines + [""], misses


ANSWER_COLUMNS = (
    ("model", "model alone"),
    ("matches", "matches alone (pair with image 1)"),
    ("averaged", "matches, averaged over every pair"),
    ("both", "model + matches (served)"),
)


def answers_lines(on: dict) -> tuple[list[str], list[str]]:
    """The geometry=on run's pairs under its four answers, by backdrop (by_gap_answers), and the buckets of the
    scene backdrops where the served answer falls below the better of the model alone and the matches alone (the
    bar of issue 30)."""
    lines = [
        "## Every pair of the set, by backdrop (issue 30)",
        "",
        "From the geometry=on run alone: the same pairs under its four answers. Matches alone: each image's "
        "relative rotation to image 1 from their own pair (plain SIFT + poselib), the identity where that pair is "
        "untrusted. Averaged: the rotations averaged over every trusted pair of the set (model/multiview/"
        "averaging.py), the identity where no chain of trusted pairs reaches image 1. Served: ADen's hypotheses "
        "and the averaged rotation, each scored against the image's pairs that agree with the solution "
        "(model/multiview/evidence.py).",
        "",
    ]
    misses = []
    for group, styles in on.get("by_gap_answers", {}).items():
        for style, buckets in styles.items():
            lines += [
                f"**{group} categories, {style} backdrop**",
                "",
                "| angle between views | pairs | " + " | ".join(name for _, name in ANSWER_COLUMNS) + " |",
                "|---|---|" + "---|" * len(ANSWER_COLUMNS),
            ]
            for bucket, row in buckets.items():
                cells = [f"{row[key]:.1f}" for key, _ in ANSWER_COLUMNS]
                lines.append(f"| {bucket} deg | {row['pairs']} | " + " | ".join(cells) + " |")
                better = max(row["model"], row["matches"])
                if style == "room" and row["both"] < better:
                    misses.append(f"{group} categories, {bucket} deg: {row['both']:.1f} < {better:.1f}")
            lines.append("")
    return lines, misses


def trust_lines(trust: dict) -> list[str]:
    """experiments/geometry_trust.py's tables: how often a pair's essential matrix is right, by the ceiling on how
    well a homography explains the same matches, over all pairs and by backdrop."""
    lines = [
        "## Which pairs to trust, on the validation split",
        "",
        f"Every pair of frames of the first sequences of each val category ({trust['pairs']} pairs; "
        f"`{trust['command']}`). A pair with at least 15 essential-matrix inliers is trusted when a homography "
        "explains fewer than the ceiling times as many matches (model/two_view/epipolar.py MAX_HOMOGRAPHY_RATIO; "
        "inf: no such check). Each cell: the share of the bucket's pairs trusted, and the share of those whose "
        "rotation is within 15 degrees of the truth. No box: the matches read the whole frames.",
        "",
    ]
    groups = [("all backdrops", trust["by_ceiling"])] + [(f"{b} backdrop", t) for b, t in trust["by_backdrop"].items()]
    for title, table in groups:
        buckets = list(next(iter(table.values())))
        lines += [
            f"**{title}**",
            "",
            "| homography ceiling | " + " | ".join(f"{b} deg: trusted / right" for b in buckets) + " |",
            "|---" * (len(buckets) + 1) + "|",
        ]
        for ceiling, row in table.items():
            cells = [f"{row[b]['trusted_%']:.0f} % / {row[b]['right_of_trusted_%']:.0f} %" for b in buckets]
            lines.append(f"| {ceiling} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def anchoring_lines(on: dict) -> list[str]:
    """The geometry=on run's pairs of well-posed and of symmetric objects, split by whether the matches anchor both
    images to image 1 (by_gap_anchoring): where the combination answers with the matches, and where with the model
    alone."""
    groups = on.get("by_gap_anchoring", {})
    if not any(groups.values()):
        return []
    lines = [
        "## Where the matches speak: pairs anchored to image 1, and the rest",
        "",
        "From the geometry=on run alone, the same pairs under its three answers. A pair is "
        "anchored when both its images are image 1 or trusted in their own pair with image 1, so that the matches "
        "alone fix its relative rotation. On anchored pairs, the combination's top is the matches' rotation unless "
        "one of the model's hypotheses explains the matches about as well and the model ranks it higher: where "
        "matches alone win there, the model's ranking overruled a right essential matrix. On the other pairs, "
        "matches alone answer with the identity for the "
        "untrusted image (the prior), and model + matches with the model's own ranking: there, the combination "
        "can only be as good as the model is against the identity.",
        "",
    ]
    for group, classes in groups.items():
        for cls in ("well-posed", "symmetric"):
            if cls in classes:
                lines += _anchoring_tables(f"{group} categories, {cls} objects", classes[cls])
    return lines


def _anchoring_tables(title: str, parts: dict) -> list[str]:
    lines = []
    for part in ("anchored", "unanchored"):
        buckets = parts.get(part, {})
        if buckets:
            lines += [
                f"**{title}, {part} pairs**",
                "",
                "| angle between views | pairs | model alone | matches alone | model + matches |",
                "|---|---|---|---|---|",
            ]
            for bucket, row in buckets.items():
                cells = [f"{row[answer]:.1f}" for answer in ("model", "matches", "both")]
                lines.append(f"| {bucket} deg | {row['pairs']} | " + " | ".join(cells) + " |")
            lines.append("")
    return lines


def answer_misses(on: dict) -> tuple[int, int, int]:
    """A run's buckets where the served answer misses: on the room backdrop below the better of the model alone and
    the matches alone (issue 30's bar); on the other backdrops more than 1 point below the model alone; and the
    buckets judged."""
    room = other = judged = 0
    for styles in on.get("by_gap_answers", {}).values():
        for style, buckets in styles.items():
            for row in buckets.values():
                judged += 1
                if style == "room":
                    room += row["both"] < max(row["model"], row["matches"])
                else:
                    other += row["both"] < row["model"] - 1.0
    return room, other, judged


def served_gain(on: dict, style: str) -> float | None:
    """Served minus model alone (points of Acc@15) over a backdrop's pairs, every group and bucket pooled."""
    pairs = both = model = 0.0
    for styles in on.get("by_gap_answers", {}).values():
        for row in styles.get(style, {}).values():
            pairs, both, model = (
                pairs + row["pairs"],
                both + row["both"] * row["pairs"],
                model + row["model"] * row["pairs"],
            )
    return None if not pairs else (both - model) / pairs


def veto_cell(meta: dict) -> str:
    """The model's veto of a run: its least mass (absolute) or share of its densest region's (relative) within the
    radius, or 0 (none)."""
    mass, ratio = meta.get("geometry_min_mass", 0.0), meta.get("geometry_min_ratio", 0.0)
    radius = f" within {meta.get('geometry_model_radius', 30.0):g} deg"
    parts = ([f"mass {mass}"] if mass else []) + ([f"{ratio} of the densest"] if ratio else [])
    return " and ".join(parts) + radius if parts else "0"


def val_lines(runs: list[Path], off: Path | None, only: Path | None) -> list[str]:
    """The guidance sweep on val: each setting's figures and its missed buckets (answer_misses); the setting kept
    has the fewest, then the higher mean. Given the model alone and the matches alone on the same sets, also the
    by-class buckets below the better of the two (issue 18's bar)."""
    baselines = {m: json.loads(p.read_text()) for m, p in (("off", off), ("only", only)) if p is not None}
    sweep = [json.loads(path.read_text()) for path in runs]
    judged = len(baselines) == 2
    lines = [
        "## The guidance on the validation split",
        "",
        "Translation scored: `best`, each rotation scored with the translation that fits the matches best (the "
        "service's); `hypothesis`, with the one the hypothesis implies with image 1's canonical pose, T - R [0, 0, 1] "
        "(`--geometry-translation hypothesis`). Ranking: what orders a guided photo's hypotheses, the "
        "discriminator's guided logits or the model's own ranking (MM) weighted by them (`--geometry-ranking`). "
        "Veto: what the model's tempered softmax must put near the matches' rotation for them to guide the photo: "
        "an absolute mass (`--geometry-min-mass`) or a share of the most it puts that near any of its own hypotheses "
        "(`--geometry-min-ratio`); 0: none. Served - model: points of Acc@15 the matches add "
        "over the model alone on the same pairs, by backdrop. Missed: room buckets below the better of the model "
        "alone and the matches alone, and photo or flat buckets more than 1 point below the model alone.",
        "",
        f"{box_note([*sweep, *baselines.values()])} {MATCHES_WHOLE}",
        "",
        "| weight | translation scored | ranking | veto | top-1 Acc@15, seen categories (mean over N) "
        "| served - model, room | served - model, photo | missed buckets |"
        + (" by class, below the better alone |" if judged else "")
        + " command |",
        "|---|---|---|---|---|---|---|---|" + ("---|" if judged else "") + "---|",
    ]
    for run in sweep:
        meta = run["meta"]
        mean = sum(row["rot_acc@15"] for row in run["seen"].values()) / len(run["seen"])
        room, other, total = answer_misses(run)
        gains = [served_gain(run, style) for style in ("room", "photo")]
        cells = [
            str(meta["geometry_weight"]),
            meta.get("geometry_translation", "best"),  # runs made before the option: the best
            meta.get("geometry_ranking", "discriminator"),
            veto_cell(meta),
            f"{mean:.2f}",
            *["-" if gain is None else f"{gain:+.1f}" for gain in gains],
            f"{room + other} of {total}",
        ]
        if judged:
            results = {**baselines, "on": run}
            misses = 0
            for group, classes in run["by_gap"].items():
                for cls in ("well-posed", "symmetric"):
                    if cls in classes:
                        misses += len(table(results, "by_gap", group, cls, "")[1])
            cells.append(f"{misses} of {_count(results, 'by_gap')}")
        lines.append("| " + " | ".join(cells) + f" | `{meta['command']}` |")
    served = GeometrySettings()
    lines += [
        "",
        f"Served (model/two_view/settings.py, where the choice is explained): weight {served.weight}, ranking "
        f"{served.ranking}, veto "
        + veto_cell(
            {
                "geometry_min_mass": served.min_model_mass,
                "geometry_min_ratio": served.min_model_ratio,
                "geometry_model_radius": served.model_radius_deg,
            }
        )
        + ".",
    ]
    return [*lines, ""]


def sweep_lines(args: argparse.Namespace) -> list[str]:
    """The validation sweep and the trust study, where given."""
    lines = val_lines(args.val, args.val_off, args.val_only) if args.val else []
    if args.trust:
        lines += trust_lines(json.loads(args.trust.read_text()))
    return lines


def _count(results: dict, key: str) -> int:
    return sum(
        len(buckets)
        for group, classes in results["off"][key].items()
        for cls, buckets in classes.items()
        if cls in ("well-posed", "symmetric")
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--on", type=Path, required=True, help="aden evaluate --geometry on's JSON")
    for mode in ("off", "only"):  # the three-run tables of issue 18, where given
        parser.add_argument(f"--{mode}", type=Path, default=None)
    parser.add_argument(
        "--val", type=Path, nargs="*", default=[], metavar="FILE", help="--geometry on runs on val, one a weight"
    )
    parser.add_argument("--trust", type=Path, default=None, help="experiments/geometry_trust.py's JSON")
    parser.add_argument("--val-off", type=Path, default=None, help="the model alone on the --val runs' sets")
    parser.add_argument("--val-only", type=Path, default=None, help="the matches alone on the --val runs' sets")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    results = {m: json.loads(getattr(args, m).read_text()) for m in ("off", "only", "on") if getattr(args, m)}
    meta = results["on"]["meta"]
    lines = [
        "# Geometry-guided ranking: the model, the photos' matches, and both",
        "",
        "Written by `model/reports/geometry.py` from `aden evaluate` runs; do not edit by hand. Top-1 "
        "rotation Acc@15 (%) of ordered image pairs, pooled over N = 2..8, by the true angle between the two views. "
        "The matches are served geometry=on's (service/geometry.py): SIFT at model/two_view/settings.py's "
        "SESSION_FEATURE_MAX_SIDE, SESSION_MAX_FEATURES and SESSION_CONTRAST_THRESHOLD on each photo, every pair of "
        "the set matched (mutual ratio test) and fitted by poselib's LO-RANSAC, a pair trusted with at least "
        "MIN_INLIERS inliers (no homography rule across a set: model/multiview/view_graph.py), the rotations "
        "averaged over the trusted pairs. Model + matches: ADen's hypotheses and the averaged rotation, ranked by "
        "the model's calibrated log-probability (the discriminator's logit over the checkpoint's temperature) plus "
        "the weight times the truncated Sampson log-likelihood under each of the image's agreeing pairs, a match "
        "the hypothesis puts behind either camera counted as a mismatch "
        f"(weight {meta.get('geometry_weight')}), ordered by "
        + (
            "the model's own ranking (MM) with those guided log-probabilities as its weights"
            if meta.get("geometry_ranking") == "model"
            else "the guided log-probability"
        )
        + (
            f"; a photo's matches guide it only where the model's tempered softmax puts {veto_cell(meta)} of their "
            "rotation (the model's veto: an absolute mass, or a share of the most it puts that near any of its own "
            "hypotheses), elsewhere its answer is the model's alone"
            if meta.get("geometry_min_mass") or meta.get("geometry_min_ratio")
            else ""
        )
        + ". The answers are compared on the same sets.",
        "",
        f"Model `{meta['checkpoint']}` on `{meta['data']}`, split {meta['split']}, first {meta['max_sequences']} "
        f"sequences of each category; {meta['hardware']}. Commands:",
        "",
        *[f"- `{results[m]['meta']['command']}` ({results[m]['meta']['seconds']} s)" for m in results],
        "",
        # The tables compare these runs bucket by bucket: box_note refuses runs of different box modes.
        f"{box_note(list(results.values()))} {MATCHES_WHOLE}",
        "",
    ]
    answers, answer_misses = answers_lines(results["on"])
    lines += [
        "## The bar (issue 30)",
        "",
        "- On the scene backdrops (room), model + matches at least the better of the model alone and the matches "
        "alone in every bucket: "
        + (
            "**met**."
            if not answer_misses
            else f"**not met** in {len(answer_misses)}: " + "; ".join(answer_misses) + "."
        ),
        "",
        *answers,
    ]
    if "off" not in results or "only" not in results:
        lines += sweep_lines(args)
        args.out.write_text("\n".join(lines))
        print("\n".join(lines))
        return 0
    tables, misses = [], []
    for group in results["off"]["by_gap"]:
        for cls in ("well-posed", "symmetric"):
            if cls in results["off"]["by_gap"][group]:
                found, missed = table(results, "by_gap", group, cls, f"{group} categories, {cls} objects")
                tables, misses = tables + found, misses + missed
    backdrop_tables, backdrop_misses = [], []
    for group, styles in results["off"].get("by_gap_backdrop", {}).items():
        for style in styles:
            if style != "room":  # backgrounds that do not belong to one scene: a panned photo, a flat colour
                found, missed = table(results, "by_gap_backdrop", group, style, f"{group} categories, {style} backdrop")
                backdrop_tables, backdrop_misses = backdrop_tables + found, backdrop_misses + missed
    lines += [
        "## The three runs (issue 18)",
        "",
        "- Model + matches at least the better of the two alone in every bucket: "
        + (
            "**met**."
            if not misses
            else f"**not met** in {len(misses)} of {_count(results, 'by_gap')}: " + "; ".join(misses) + "."
        ),
    ]
    if backdrop_tables:
        lines.append(
            "- Never more than 1 point below the model alone where the backgrounds do not belong to one scene: "
            + ("**met**." if not backdrop_misses else "**not met**: " + "; ".join(backdrop_misses) + ".")
        )
    lines += ["", *tables]
    if backdrop_tables:
        lines += ["## Backgrounds that do not belong to one scene", "", *backdrop_tables]
    lines += anchoring_lines(results["on"])
    lines += sweep_lines(args)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
