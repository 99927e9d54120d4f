"""Issue 29's goals on data v2's test splits, from `make learn-e2e-test`'s evaluations: a section of docs/learning.md.

    python scripts/e2e_test_report.py --evals docs/learning/e2e-test --markdown docs/learning.md

Reads `<model>-test.json` (held-out objects, seen and unseen categories) and `<model>-test_seen.json` (new sequences
of training objects) for the models `warmup` (the run's pose-regression warm start) and `aden`. Top-1 Acc@15 is
averaged over N = 2..8, each N pooled over the sets of a symmetry class; "all held-out" pools the seen and unseen
categories' sets.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from model.evaluation.sections import splice_section  # noqa: E402

SECTION = "e2e-test"
MODELS = {"warmup": "warm start (pose regression, M = 1)", "aden": "ADen (M = 500, discriminator's top-1)"}
HELD_OUT_GOAL = 30.0
SEEN_OBJECTS_GOAL = 45.0
METRIC = "rot_acc@15"


def pooled_over_n(tables: list[dict], metric: str = METRIC) -> float | None:
    """The mean over N of the metric pooled over the sets of every table (N -> row with "sets")."""
    tables = [t for t in tables if t]
    if not tables:
        return None
    means = []
    for n in tables[0]:
        rows = [t[n] for t in tables if n in t and t[n]["sets"] > 0]
        sets = sum(r["sets"] for r in rows)
        if sets:
            means.append(sum(r[metric] * r["sets"] for r in rows) / sets)
    return sum(means) / len(means) if means else None


def class_table(results: dict, group: str, symmetry_class: str) -> dict:
    return results["symmetry"].get(group, {}).get(symmetry_class, {})


def figures(held_out: dict | None, seen_objects: dict | None) -> dict[str, float | None]:
    out: dict[str, float | None] = {}
    if held_out is not None:
        seen, unseen = (class_table(held_out, g, "well-posed") for g in ("seen", "unseen"))
        out["held-out seen categories"] = pooled_over_n([seen])
        out["held-out unseen categories"] = pooled_over_n([unseen])
        out["held-out"] = pooled_over_n([seen, unseen])
        symmetric = [class_table(held_out, g, "symmetric") for g in ("seen", "unseen")]
        out["held-out symmetric, symmetry-aware"] = pooled_over_n(symmetric, "sym_rot_acc@15")
        out["held-out symmetric prior, symmetry-aware"] = pooled_over_n(symmetric, "prior_sym_rot_acc@15")
    if seen_objects is not None:
        out["new sequences"] = pooled_over_n([class_table(seen_objects, g, "well-posed") for g in ("seen", "unseen")])
        symmetric = [class_table(seen_objects, g, "symmetric") for g in ("seen", "unseen")]
        out["new sequences symmetric, symmetry-aware"] = pooled_over_n(symmetric, "sym_rot_acc@15")
        out["new sequences symmetric prior, symmetry-aware"] = pooled_over_n(symmetric, "prior_sym_rot_acc@15")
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
        "Written by `scripts/e2e_test_report.py` (`make learn-e2e-test`): top-1 Acc@15 (%), the mean over N = 2..8 of"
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
    lines += ["", 'Goals (the issue\'s "Done when"), for ADen:', ""]
    aden, warmup = rows.get("aden", {}), rows.get("warmup", {})
    lines.append(
        f"- held-out objects, well-posed, at least {HELD_OUT_GOAL:.0f} %: "
        f"{verdict(aden.get('held-out'), HELD_OUT_GOAL)}"
    )
    lines.append(
        f"- new sequences of training objects, well-posed, at least {SEEN_OBJECTS_GOAL:.0f} %: "
        f"{verdict(aden.get('new sequences'), SEEN_OBJECTS_GOAL)}"
    )
    for key, label in (("held-out", "held-out objects"), ("new sequences", "new sequences")):
        if aden.get(key) is not None and warmup.get(key) is not None:
            met = "met" if aden[key] >= warmup[key] else "not met"
            lines.append(
                f"- ADen's top-1 at least the regression's on {label}: "
                f"{aden[key]:.1f} against {warmup[key]:.1f} %: {met}"
            )
    for prefix, label in (("held-out", "held-out objects"), ("new sequences", "new sequences")):
        model_sym, prior = (
            aden.get(f"{prefix} symmetric, symmetry-aware"),
            aden.get(f"{prefix} symmetric prior, symmetry-aware"),
        )
        if model_sym is not None and prior is not None:
            met = "met" if model_sym >= prior else "not met"
            lines.append(
                f"- symmetric objects, {label}: symmetry-aware top-1 at least the identity prior's: "
                f"{model_sym:.1f} against {prior:.1f} %: {met}"
            )
    lines += ["", "Commands:", ""] + [f"- `{c}`" for c in commands]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evals", type=Path, default=ROOT / "docs" / "learning" / "e2e-test")
    parser.add_argument("--markdown", type=Path, default=ROOT / "docs" / "learning.md")
    args = parser.parse_args(argv)
    body = section(args.evals)
    args.markdown.write_text(splice_section(args.markdown.read_text(), SECTION, body))
    print(body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
