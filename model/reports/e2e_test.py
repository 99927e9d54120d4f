"""Issue 29's goals on data v2's test splits, from `make learn-e2e-test`'s evaluations: a section of docs/learning.md.

    python -m model.reports.e2e_test --evals docs/learning/e2e-test --markdown docs/learning.md

Reads `<model>-test.json` (held-out objects, seen and unseen categories) and `<model>-test_seen.json` (new sequences
of training objects) for the models `photos` (the shipped model on photos alone), `warmup` (the run's pose-regression
warm start), `aden` and `aden-mm` (its hypotheses ranked by MM), and, with --ranking-evals, one checkpoint's val
sample ranked every way. Top-1 Acc@15 is averaged over N = 2..8, each N pooled over the sets of a symmetry class;
"all held-out" pools the seen and unseen categories' sets.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from model.evaluation.pooled import class_figure, class_table, pooled_over_n
from model.evaluation.sections import splice_section

ROOT = Path(__file__).resolve().parents[2]

SECTION = "e2e-test"
RANKING_SECTION = "e2e-ranking"
MODELS = {
    "photos": "the shipped model on photos alone, as users send them (the box finder's crops: `make benchmark-photos`;"
    " every other row crops at the object's mask box)",
    "warmup": "warm start (pose regression, M = 1)",
    "aden": "ADen (M = 500, ranked by the discriminator: the paper's)",
    "aden-mm": "ADen (M = 500, ranked by MM: the discriminator's softmax spread over its own samples)",
    "shipped": "the shipped model (ADen, MM at the discriminator's top candidates, calibrated: `make ship-e2e`)",
    "grid500": "the shipped model's discriminator scoring a uniform grid of 500 rotations (first 2 test sequences a"
    " category: `make learn-e2e-grid`)",
    "grid50000": "the same on a grid of 50,000 rotations (the same sequences)",
}
ADEN_MODELS = ("aden", "aden-mm", "shipped")
HELD_OUT_GOAL = 30.0
SEEN_OBJECTS_GOAL = 45.0


def figures(held_out: dict | None, seen_objects: dict | None) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    for prefix, results in (("held-out", held_out), ("new sequences", seen_objects)):
        if results is None:
            continue
        out[prefix] = class_figure(results, "well-posed")
        out[f"{prefix} symmetric, symmetry-aware"] = class_figure(results, "symmetric", "sym_rot_acc@15")
        out[f"{prefix} symmetric prior, symmetry-aware"] = class_figure(results, "symmetric", "prior_sym_rot_acc@15")
    if held_out is not None:
        for group in ("seen", "unseen"):
            out[f"held-out {group} categories"] = pooled_over_n([class_table(held_out, group, "well-posed")])
    return out


def load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def trained(results: dict | None) -> str:
    if results is None:
        return "-"
    meta = results["meta"].get("trained", {})
    parts = [f"step {meta['train_steps']}" if "train_steps" in meta else ""]
    if "train_hours" in meta:
        parts.append(f"{float(meta['train_hours']):.2f} h in all")
    return ", ".join(p for p in parts if p) or "-"


def cell(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def verdict(value: float | None, goal: float) -> str:
    if value is None:
        return "not measured"
    return f"{value:.1f} % against {goal:.0f} %: {'met' if value >= goal else 'not met'}"


def goal_lines(aden: dict, warmup: dict, sample: str = "") -> list[str]:
    """The issue's goals for one model's figures; `sample` names where the symmetric figures come from."""
    lines = [
        f"- held-out objects, well-posed, at least {HELD_OUT_GOAL:.0f} %: "
        f"{verdict(aden.get('held-out'), HELD_OUT_GOAL)}",
        f"- new sequences of training objects, well-posed, at least {SEEN_OBJECTS_GOAL:.0f} %: "
        f"{verdict(aden.get('new sequences'), SEEN_OBJECTS_GOAL)}",
    ]
    for key, label in (("held-out", "held-out objects"), ("new sequences", "new sequences")):
        if aden.get(key) is not None and warmup.get(key) is not None:
            met = "met" if aden[key] >= warmup[key] else "not met"
            lines.append(
                f"- top-1 at least the regression's on {label}: {aden[key]:.1f} against {warmup[key]:.1f} %: {met}"
            )
    for prefix, label in (("held-out", "held-out objects"), ("new sequences", "new sequences")):
        sym, prior = (
            aden.get(f"{prefix} symmetric, symmetry-aware"),
            aden.get(f"{prefix} symmetric prior, symmetry-aware"),
        )
        if sym is not None and prior is not None:
            met = "met" if sym >= prior else "not met"
            lines.append(
                f"- symmetric objects, {label}{sample}: symmetry-aware top-1 at least the identity prior's: "
                f"{sym:.1f} against {prior:.1f} %: {met}"
            )
    return lines


def section(evals: Path) -> str:
    rows, found, commands = {}, {}, []
    for model in MODELS:
        held_out, seen_objects = load(evals / f"{model}-test.json"), load(evals / f"{model}-test_seen.json")
        if held_out is None and seen_objects is None:
            continue
        rows[model] = figures(held_out, seen_objects)
        found[model] = held_out or seen_objects
        commands += [r["meta"]["command"] for r in (held_out, seen_objects) if r is not None]
    columns = (
        "held-out seen categories",
        "held-out unseen categories",
        "held-out",
        "new sequences",
        "held-out symmetric, symmetry-aware",
        "held-out symmetric prior, symmetry-aware",
        "new sequences symmetric, symmetry-aware",
        "new sequences symmetric prior, symmetry-aware",
    )
    lines = [
        "### Issue 29's goals on data v2's test splits",
        "",
        "Written by `model/reports/e2e_test.py` (`make learn-e2e-test`): top-1 Acc@15 (%), the mean over N = 2..8 of"
        " each N pooled over a class's sets; held-out objects (split test: held-out instances of the training"
        " categories, and the unseen categories) and new sequences of training objects (split test_seen). Well-posed"
        " objects unless the column says symmetric; the symmetry-aware columns count a rotation within 15° of any"
        " of the object's symmetric equivalents, and the prior is the identity rotation.",
        "",
        "| model | trained | " + " | ".join(columns) + " |",
        "|---|---|" + "---|" * len(columns),
    ]
    for model, figs in rows.items():
        lines.append(
            f"| {MODELS[model]} | {trained(found[model])} | " + " | ".join(cell(figs.get(c)) for c in columns) + " |"
        )
    warmup = rows.get("warmup", {})
    for model in (m for m in ADEN_MODELS if m in rows):
        lines += ["", f'Goals (the issue\'s "Done when") for {MODELS[model]}:', ""]
        larger = larger_symmetric_figures(evals, model)
        lines += goal_lines({**rows[model], **larger}, warmup, " (the larger sample below)" if larger else "")
    lines += symmetric_sample_lines(evals)
    shipped = [(split, load(evals / f"shipped-{split}.json")) for split in ("test", "test_seen")]
    shipped += [(f"{split}, photos only", load(evals / f"photos-{split}.json")) for split in ("test", "test_seen")]
    if any(results is not None for _, results in shipped):
        lines += ["", *confidence_lines(shipped)]
    lines += ["", "Commands:", ""] + [f"- `{c}`" for c in commands]
    return "\n".join(lines)


SPLIT_NAMES = {"test": "held-out objects", "test_seen": "new sequences"}
PREFIXES = {"test": "held-out", "test_seen": "new sequences"}


def larger_symmetric_figures(evals: Path, model: str) -> dict[str, float | None]:
    """A model's symmetric figures from `make e2e-symmetric`'s larger sample, where it has one: they decide the
    symmetric goal, the 8 sequences a category holding few symmetric objects."""
    out: dict[str, float | None] = {}
    for split, prefix in PREFIXES.items():
        results = load(evals / f"{model}-symmetric-{split}.json")
        if results is None:
            continue
        out[f"{prefix} symmetric, symmetry-aware"] = class_figure(results, "symmetric", "sym_rot_acc@15")
        out[f"{prefix} symmetric prior, symmetry-aware"] = class_figure(results, "symmetric", "prior_sym_rot_acc@15")
    return out


def symmetric_sample_lines(evals: Path) -> list[str]:
    """The symmetric goal on `make e2e-symmetric`'s larger sample: symmetric objects' sequences only."""
    found = {
        (model, split): load(evals / f"{model}-symmetric-{split}.json")
        for model in ("shipped", "warmup")
        for split in SPLIT_NAMES
    }
    if all(results is None for results in found.values()):
        return []
    lines = [
        "",
        "Symmetric objects on a larger sample (`make e2e-symmetric`: the first sequences of symmetric objects"
        " only, up to 24 a category, 2 orders; the 8 sequences a category above hold few):",
        "",
        "| model | split | sets an N | symmetric, symmetry-aware | identity prior, symmetry-aware | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for (model, split), results in found.items():
        if results is None:
            continue
        sym = class_figure(results, "symmetric", "sym_rot_acc@15")
        prior = class_figure(results, "symmetric", "prior_sym_rot_acc@15")
        tables = [class_table(results, group, "symmetric") for group in ("seen", "unseen")]
        sets = sum(t["2"]["sets"] for t in tables if "2" in t)
        verdict = "-" if sym is None or prior is None else ("met" if sym >= prior else "not met")
        label = MODELS[model].split(" (")[0]
        lines.append(f"| {label} | {SPLIT_NAMES[split]} | {sets} | {cell(sym)} | {cell(prior)} | {verdict} |")
    return lines


def confidence_lines(shipped: list[tuple[str, dict | None]]) -> list[str]:
    """How well the shipped model's confidence (mass_within_15deg of its top-1) says when the top-1 is right."""
    lines = [
        "The shipped model's confidence (`mass_within_15deg` of its top-1, every class of object; 15-bin ECE"
        ' against "top-1 within 15° of the truth", `aden evaluate`\'s calibration section):',
        "",
        "| split | temperature | ECE | mean confidence | top-1 accuracy | accuracy where confidence < 0.2 |"
        " accuracy where confidence >= 0.8 | images |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for split, results in shipped:
        if results is None:
            continue
        for label, entry in results["calibration"].items():
            top1 = entry["top1"]
            low = binned_accuracy(top1["bins"], low_confidence)
            high = binned_accuracy(top1["bins"], high_confidence)
            lines.append(
                f"| {split} ({label}) | {entry['temperature']:.3g} | {top1['ece']:.3f} | "
                f"{top1['mean_confidence']:.3f} | {top1['accuracy']:.3f} | {low} | {high} | {entry['images']} |"
            )
    return lines


def low_confidence(bin_: dict) -> bool:
    """A reliability bin wholly under 0.2 (the README's "where confidence is under 0.2")."""
    return bin_["upper"] <= 0.2 + 1e-9


def high_confidence(bin_: dict) -> bool:
    return bin_["lower"] >= 0.8 - 1e-9


def bin_accuracy(bins: list[dict], keep) -> tuple[float | None, int]:
    """The top-1 accuracy pooled over the reliability bins `keep` selects (None where they hold no image), and
    their image count."""
    chosen = [b for b in bins if keep(b) and b["count"]]
    count = sum(b["count"] for b in chosen)
    return (sum(b["count"] * b["accuracy"] for b in chosen) / count if count else None), count


def binned_accuracy(bins: list[dict], keep) -> str:
    accuracy, count = bin_accuracy(bins, keep)
    return "-" if accuracy is None else f"{accuracy:.3f} ({count})"


def ranking_section(evals: Path) -> str:
    """One checkpoint on one val sample, ranked in each way `aden evaluate` offers (make learn-e2e-ranking)."""
    results = sorted((json.loads(p.read_text()) for p in evals.glob("val-*.json")), key=lambda r: r["meta"]["command"])
    lines = [
        "### Ranking the same hypotheses: ADen's discriminator against the density of its own samples",
        "",
        "Written by `model/reports/e2e_test.py` (`make learn-e2e-ranking`): one ADen checkpoint, one val sample (the"
        " run's: 4 sequences a category, 2 orders), the same generated hypotheses ranked in each way; Acc@15 (%),"
        " the mean over N = 2..8 of each N pooled over a class's sets. discriminator: its logits (the paper's);"
        " kde: the density of the generated set at each of its samples, equal weights; mm: the same density with the"
        " discriminator's softmax as the weights; --hypotheses m: only the first m queries' hypotheses.",
        "",
        "| ranking | hypotheses | trained | well-posed top-1 | well-posed top-5 | well-posed best of M |"
        " symmetric, symmetry-aware top-1 | symmetric prior, symmetry-aware | rank ms / set |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        meta = r["meta"]
        figs = [class_figure(r, "well-posed", k) for k in ("rot_acc@15", "top5_acc@15", "best_of_m_acc@15")]
        figs += [class_figure(r, "symmetric", k) for k in ("sym_rot_acc@15", "prior_sym_rot_acc@15")]
        rank_ms = r.get("rank_ms_per_set")
        lines.append(
            f"| {meta['ranking']} | {meta['hypotheses']} | {trained(r)} | "
            + " | ".join(cell(f) for f in figs)
            + f" | {cell(rank_ms)} |"
        )
    lines += ["", "Commands:", ""] + [f"- `{r['meta']['command']}`" for r in results]
    study = load(evals / "mm-candidates.json")
    if study is not None:
        lines += ["", *candidates_lines(study)]
    weights = load(evals / "mm-weights.json")
    if weights is not None:
        lines += ["", *weights_lines(weights)]
    return "\n".join(lines)


def weights_lines(study: dict) -> list[str]:
    """experiments/mm_weights_study.py's table: MM's weights and widths varied, against the served MM."""
    meta = study["meta"]
    lines = [
        "MM's weights and widths (`experiments/mm_weights_study.py`, one forward of the same val sample with the"
        f" shipped checkpoint, `{meta['checkpoint']}`; every class of object,"
        f" {next(iter(study['rankings'].values()))['images']} images): MM at the discriminator's top"
        f" {meta['candidates']}, its weights softmax(logits / tau), its widths (the generator's, or the one"
        " bandwidth where it predicts none) times scale; the served ranking is tau 1 scale 1. Acc@15 of each"
        " image's top-1 to the truth, and how often it is within 1° of the served one's.",
        "",
        "| ranking | Acc@15 (%) | top-1 as the served MM's (%) |",
        "|---|---|---|",
    ]
    for label, row in study["rankings"].items():
        lines.append(f"| {label} | {row['acc15']:.1f} | {row['agrees_with_mm']:.1f} |")
    return [*lines, "", f"Command: `{meta['command']}` ({meta['hardware']})"]


def candidates_lines(study: dict) -> list[str]:
    """experiments/mm_candidates_study.py's table: MM scored at the discriminator's top K only, against the full MM."""
    meta = study["meta"]
    lines = [
        "MM at fewer points (`experiments/mm_candidates_study.py`, one forward of the same val sample; every class of"
        f" object, {next(iter(study['rankings'].values()))['images']} images; {meta['threads']} thread(s), beside the"
        " training run). *candidates K*: the density at the discriminator's top K hypotheses only, against all M"
        " components (the others are ranked after them, by the discriminator); *components K*: the mixture of the"
        " top K components alone, at all M. Acc@15 of each image's top-1 to the truth; how often its top-1 is"
        " within 1° of the full MM's; the median time to score a batch of up to 16 sets.",
        "",
        "| ranking | Acc@15 (%) | top-1 as the full MM's (%) | ms / batch |",
        "|---|---|---|---|",
    ]
    for label, row in study["rankings"].items():
        lines.append(
            f"| {label} | {row['acc15']:.1f} | {row['agrees_with_mm']:.1f} | {row['median_ms_per_batch']:.1f} |"
        )
    return [*lines, "", f"Command: `{meta['command']}` ({meta['hardware']})"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evals", type=Path, default=ROOT / "docs" / "learning" / "e2e-test")
    parser.add_argument("--ranking-evals", type=Path, default=None, help="make learn-e2e-ranking's evaluations")
    parser.add_argument("--markdown", type=Path, default=ROOT / "docs" / "learning.md")
    args = parser.parse_args(argv)
    text = args.markdown.read_text()
    body = section(args.evals)
    text = splice_section(text, SECTION, body)
    if args.ranking_evals is not None:
        ranking = ranking_section(args.ranking_evals)
        text = splice_section(text, RANKING_SECTION, ranking)
        body += "\n\n" + ranking
    args.markdown.write_text(text)
    print(body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
