"""docs/model_card.md and the README's figures (issue 46): the shipped model, what it is and what it measured.

    python -m model.reports.model_card        # make model-card

Reads only committed records: the checkpoint's metadata (model/weights/aden_cpu.safetensors), its photos-only
temperature (model/weights/aden_cpu.photos.json) and `aden evaluate`'s results in docs/learning/e2e-test/. The card
lists every figure with the run behind it (split, box mode, sample, command, hardware); the README's figure lines
between CARD_START and CARD_END are written from the same numbers, so neither is typed by hand. The boxes line
inside that block belongs to `aden box-finder report`: it is carried over as it stands.
"""

from __future__ import annotations

import argparse
import json
import shlex
from dataclasses import dataclass
from pathlib import Path

from model.box_finder.report import README_END as BOXES_END
from model.box_finder.report import README_START as BOXES_START
from model.checkpoint import read_metadata
from model.evaluation.comparison import BOX_LABELS, box_mode, split_label
from model.evaluation.pooled import class_figure, class_table, pooled_over_n
from model.photos_temperature import record_path
from model.portable_paths import portable
from model.reports.e2e_test import bin_accuracy, high_confidence, low_confidence

ROOT = Path(__file__).resolve().parents[2]
EVALS = ROOT / "docs" / "learning" / "e2e-test"
CHECKPOINT = ROOT / "model" / "weights" / "aden_cpu.safetensors"
CARD = ROOT / "docs" / "model_card.md"
README = ROOT / "README.md"

CARD_START = "<!-- model card: written by python -m model.reports.model_card -->"
CARD_END = "<!-- /model card -->"

# The runs the card reads, by file stem under the evals folder.
RUNS = (
    "shipped-test",
    "shipped-test_seen",
    "warmup-test",
    "warmup-test_seen",
    "shipped-symmetric-test",
    "shipped-symmetric-test_seen",
    "photos-test",
    "photos-test_seen",
)

# README figures no committed JSON holds: their runs write under runs/, which git ignores. They stay in the README,
# outside the generated block, until their JSON is committed; the card says so rather than retyping them.
UNSOURCED = (
    (
        "`geometry=on` by the angle between the views (docs/geometry.md)",
        "runs/geometry/geometry-{off,only,on}.json (`make geometry-benchmark`)",
    ),
    (
        "capture sessions: Acc@15 over all pairs of frames (docs/capture.md)",
        "runs/capture/test.json (`make capture-eval`)",
    ),
    (
        "the machine the model was trained on (its cores; the README no longer says)",
        "the checkpoint's metadata records no hardware, docs/learning/e2e_run.json only the host's name",
    ),
)


@dataclass(frozen=True)
class Figure:
    label: str
    value: float
    run: str  # the stem of the JSON it comes from
    kind: str = "percent"  # percent (already x100), ece, count

    @property
    def shown(self) -> str:
        return {"percent": f"{self.value:.1f} %", "ece": f"{self.value:.3f}", "count": f"{self.value:.0f}"}[self.kind]


def load_runs(evals: Path) -> dict[str, dict]:
    return {name: json.loads((evals / f"{name}.json").read_text()) for name in RUNS}


def sequences(results: dict, symmetry_class: str) -> int:
    """How many sequences a class's figure pools: every sequence gives one set per order at the smallest N."""
    tables = [class_table(results, group, symmetry_class) for group in ("seen", "unseen")]
    smallest = min((int(n) for t in tables for n in t), default=None)
    sets = sum(t[str(smallest)]["sets"] for t in tables if str(smallest) in t)
    return sets // results["meta"]["orders"]


def calibrated(results: dict) -> dict:
    """The run's confidence as served: top-1 `mass_within_15deg` at the checkpoint's temperature."""
    return results["calibration"]["calibrated"]["top1"]


def accuracy_figures(runs: dict[str, dict]) -> dict[str, Figure]:
    """Top-1 Acc@15 of well-posed objects, the mean over N of each N pooled over the sets (issue 29's figure)."""
    held_out = runs["shipped-test"]
    return {
        "held-out": Figure("held-out objects, well-posed", class_figure(held_out, "well-posed"), "shipped-test"),
        "held-out seen": Figure(
            "held-out objects of the training categories, well-posed",
            pooled_over_n([class_table(held_out, "seen", "well-posed")]),
            "shipped-test",
        ),
        "held-out unseen": Figure(
            "held-out objects of unseen categories, well-posed",
            pooled_over_n([class_table(held_out, "unseen", "well-posed")]),
            "shipped-test",
        ),
        "new sequences": Figure(
            "new sequences of training objects, well-posed",
            class_figure(runs["shipped-test_seen"], "well-posed"),
            "shipped-test_seen",
        ),
        "regression held-out": Figure(
            "pose regression (the run's warm start), held-out objects, well-posed",
            class_figure(runs["warmup-test"], "well-posed"),
            "warmup-test",
        ),
        "regression new sequences": Figure(
            "pose regression (the run's warm start), new sequences, well-posed",
            class_figure(runs["warmup-test_seen"], "well-posed"),
            "warmup-test_seen",
        ),
        "photos held-out": Figure(
            "photos alone, held-out objects, well-posed", class_figure(runs["photos-test"], "well-posed"), "photos-test"
        ),
        "photos new sequences": Figure(
            "photos alone, new sequences, well-posed",
            class_figure(runs["photos-test_seen"], "well-posed"),
            "photos-test_seen",
        ),
    }


def symmetric_figures(runs: dict[str, dict]) -> dict[str, Figure]:
    """Symmetric objects counted right at any symmetric equivalent, against always answering the identity."""
    out = {}
    for key, split in (("held-out", "test"), ("new sequences", "test_seen")):
        run = f"shipped-symmetric-{split}"
        results = runs[run]
        out[f"symmetric {key}"] = Figure(
            f"symmetric objects, {key}, symmetry-aware", class_figure(results, "symmetric", "sym_rot_acc@15"), run
        )
        out[f"identity {key}"] = Figure(
            f"symmetric objects, {key}, the identity, symmetry-aware",
            class_figure(results, "symmetric", "prior_sym_rot_acc@15"),
            run,
        )
        out[f"symmetric {key} sequences"] = Figure(
            f"symmetric objects, {key}: sequences", sequences(results, "symmetric"), run, "count"
        )
    return out


def confidence_figures(runs: dict[str, dict]) -> dict[str, Figure]:
    """ECE of the served confidence, and the top-1's accuracy where it is low and high (learning.md's buckets)."""
    top1 = calibrated(runs["shipped-test"])
    low, low_count = bin_accuracy(top1["bins"], low_confidence)
    high, high_count = bin_accuracy(top1["bins"], high_confidence)
    return {
        "ece held-out": Figure("confidence ECE, held-out objects", top1["ece"], "shipped-test", "ece"),
        "ece new sequences": Figure(
            "confidence ECE, new sequences", calibrated(runs["shipped-test_seen"])["ece"], "shipped-test_seen", "ece"
        ),
        "ece photos held-out": Figure(
            "confidence ECE, photos alone, held-out objects",
            calibrated(runs["photos-test"])["ece"],
            "photos-test",
            "ece",
        ),
        "accuracy low confidence": Figure(
            f"top-1 right where confidence < 0.2, held-out objects ({low_count} images)", 100 * low, "shipped-test"
        ),
        "accuracy high confidence": Figure(
            f"top-1 right where confidence >= 0.8, held-out objects ({high_count} images)", 100 * high, "shipped-test"
        ),
    }


def all_figures(runs: dict[str, dict]) -> dict[str, Figure]:
    return {**accuracy_figures(runs), **symmetric_figures(runs), **confidence_figures(runs)}


def last_stretch(recipe: dict) -> tuple[int | None, str | None]:
    """The steps and learning-rate schedule of the training command that wrote the checkpoint (its last stretch)."""
    tokens = shlex.split(recipe.get("command", ""))
    values = {a: b for a, b in zip(tokens, tokens[1:], strict=False) if a.startswith("--")}
    steps = values.get("--steps")
    return (int(steps) if steps else None), values.get("--lr-schedule")


def model_facts(checkpoint: str, metadata: dict[str, str], photos: dict | None) -> dict:
    """What the shipped model is, from its checkpoint's metadata and its photos-only temperature record."""
    config, ranking = json.loads(metadata["config"]), json.loads(metadata["ranking"])
    steps, schedule = last_stretch(json.loads(metadata.get("recipe", "{}")))
    return {
        "checkpoint": checkpoint,
        "preset": config["name"],
        "backbone": config["backbone"],
        "image_size": config["image_size"],
        "hypotheses": config["num_hypotheses"],
        "frozen_blocks": int(metadata.get("frozen_stem_blocks", 0)),
        "train_steps": int(metadata["train_steps"]),
        "train_hours": float(metadata["train_hours"]),
        "phase": metadata.get("phase"),
        "last_steps": steps,
        "schedule": schedule,
        "ranking": ranking["ranking"],
        "candidates": ranking["candidates"],
        "temperature": float(metadata["temperature"]),
        "calibration": json.loads(metadata.get("calibration", "{}")),
        "photos": photos,
    }


# ---- the README's lines ----

LEARNING = "[learning](docs/learning.md#issue-29s-goals-on-data-v2s-test-splits)"
# How the README says each box mode the figures were measured with.
CROPS = {
    "mask": "with the crop drawn around each object's mask box (the paper's protocol; `aden evaluate --boxes mask`)",
    "none": "on photos alone (`aden evaluate --boxes none`: the service's box finder draws the crop)",
}


def accuracy_line(figs: dict[str, Figure], facts: dict, mode: str) -> str:
    f = {k: v.value for k, v in figs.items()}
    decayed = f", its last {facts['last_steps']} steps with the learning rate decayed" if facts["schedule"] else ""
    return (
        f"- **It reads the viewpoint of objects it never saw, on renders:** {CROPS[mode]}, on data v2's held-out"
        f" objects (well-posed) the top-1 is within 15° of the truth for {f['held-out']:.1f} % of pairs"
        f" ({f['held-out seen']:.1f} % in the training categories, {f['held-out unseen']:.1f} % in unseen ones), and"
        f" {f['new sequences']:.1f} % on new sequences of training objects, against {f['regression held-out']:.1f} %"
        f" and {f['regression new sequences']:.1f} % for pose regression trained the same way ({LEARNING}). The"
        f" shipped model is ADen with MobileNetV2's later blocks trained for {facts['train_hours']:.1f} hours{decayed};"
        " it has never seen CO3D or real photos, so expect less on them. Against the paper's ranking and uniform"
        " rotation grids: [docs/benchmark.md](docs/benchmark.md)."
    )


def ranking_line(facts: dict) -> str:
    if facts["ranking"] != "mm":  # the sentence explains MM: a model ranked otherwise needs new words, not new numbers
        raise ValueError(f"the README's ranking line describes MM, the checkpoint ranks by {facts['ranking']}")
    return (
        "- **Its answers are ranked by MM, not by the paper's discriminator:** the discriminator's single highest"
        " logit is often a stray hypothesis while its softmax's mass sits around the answer, so the best answer is"
        f" the centre of that mass, scored at the discriminator's top {facts['candidates']} hypotheses"
        " ([api](docs/api.md#probabilities-and-calibration))."
    )


def confidence_line(figs: dict[str, Figure], mode: str) -> str:
    return (
        "- **`confidence` is calibrated and tells good answers from bad:** ECE"
        f" {figs['ece held-out'].value:.3f} on held-out objects ({BOX_LABELS[mode]}); where a photo's confidence is"
        f" under 0.2 its top-1 is right {figs['accuracy low confidence'].value:.1f} % of the time, where it is at"
        f" least 0.8, {figs['accuracy high confidence'].value:.1f} % ({LEARNING}). Threshold it."
    )


def symmetric_line(figs: dict[str, Figure]) -> str:
    f = {k: v.value for k, v in figs.items()}
    return (
        "- **Symmetric objects:** counting any symmetric equivalent as right, "
        f"{f['symmetric held-out']:.1f} % of pairs on {f['symmetric held-out sequences']:.0f} held-out sequences of"
        f" symmetric objects, against {f['identity held-out']:.1f} % for always answering the identity"
        f" ({f['symmetric new sequences']:.1f} against {f['identity new sequences']:.1f} % on new sequences of"
        " training objects)."
    )


def boxes_block(readme: str) -> str:
    """`aden box-finder report`'s block of the README, markers included, as its writer left it."""
    start, end = readme.find(BOXES_START), readme.find(BOXES_END)
    if start < 0 or end < start:
        raise ValueError(f"the README has no {BOXES_START} ... {BOXES_END} block")
    return readme[start : end + len(BOXES_END)]


def readme_body(runs: dict[str, dict], facts: dict, boxes: str) -> str:
    """The lines between CARD_START and CARD_END, the boxes block second, where it has always been."""
    figs = all_figures(runs)
    mode = box_mode(runs["shipped-test"])
    lines = [accuracy_line(figs, facts, mode), boxes, ranking_line(facts), confidence_line(figs, mode)]
    return "\n".join([*lines, symmetric_line(figs)])


def splice_readme(readme: str, body: str) -> str:
    start, end = readme.find(CARD_START), readme.find(CARD_END)
    if start < 0 or end < start:
        raise ValueError(f"the README has no {CARD_START} ... {CARD_END} block")
    return readme[: start + len(CARD_START)] + "\n" + body + "\n" + readme[end:]


# ---- the card ----


def sample(results: dict) -> str:
    meta = results["meta"]
    text = f"first {meta['max_sequences']} sequences a category" if meta.get("max_sequences") else "every sequence"
    text += f", {meta['orders']} orders, N = {min(meta['n'])}..{max(meta['n'])}"
    return f"{meta['symmetry_class']} objects only, {text}" if meta.get("symmetry_class") else text


def model_lines(facts: dict) -> list[str]:
    fit, photos = facts["calibration"], facts["photos"]
    decayed = (
        f"; its last {facts['last_steps']} steps with a {facts['schedule']} learning rate" if facts["schedule"] else ""
    )
    lines = [
        "## The model",
        "",
        f"- Checkpoint `{facts['checkpoint']}`: preset `{facts['preset']}`, ADen on a"
        f" {facts['backbone']} backbone at {facts['image_size']} px, its first {facts['frozen_blocks']} blocks frozen,"
        f" {facts['hypotheses']} hypotheses.",
        f"- Trained {facts['train_steps']} steps, {facts['train_hours']:.2f} hours in all (last phase"
        f" `{facts['phase']}`){decayed}.",
        f"- Ranking: {facts['ranking']} at the discriminator's top {facts['candidates']} candidates.",
        f"- Temperature with boxes: {facts['temperature']:.3g}, fitted by `aden calibrate` on split {fit.get('split')}"
        f" ({fit.get('max_sequences')} sequences a category, {fit.get('orders')} orders, {fit.get('images')} images;"
        f" {fit.get('hardware')}).",
    ]
    if photos is not None:
        cal = photos["calibration"]
        lines.append(
            f"- Temperature of photos sent alone: {photos['temperature']:.3g}"
            f" (`{record_path(facts['checkpoint'])}`), fitted on split {cal['split']}, boxes {cal['boxes']}"
            f" ({cal['images']} images; {cal['hardware']}): `{cal['command']}`."
        )
    return lines


def figure_table(figs: dict[str, Figure], runs: dict[str, dict], evals: str) -> list[str]:
    lines = [
        "## What it measured",
        "",
        "Top-1 Acc@15 is the mean over N of each N pooled over the sets of a class (model/evaluation/pooled.py);"
        " the confidence is the top-1's `mass_within_15deg` at the served temperature (15-bin ECE). The runs are in"
        f" `{evals}/`.",
        "",
        "| figure | value | split | box mode | sample | run | hardware |",
        "|---|---|---|---|---|---|---|",
    ]
    for fig in figs.values():
        results = runs[fig.run]
        meta = results["meta"]
        lines.append(
            f"| {fig.label} | {fig.shown} | {split_label(results)} | {BOX_LABELS[box_mode(results)]} |"
            f" {sample(results)} | {fig.run}.json | {meta['hardware']} |"
        )
    commands = [f"- {name}.json: `{runs[name]['meta']['command']}`" for name in RUNS]
    return [*lines, "", "Commands:", "", *commands]


def card(runs: dict[str, dict], facts: dict, evals: str = "docs/learning/e2e-test") -> str:
    unsourced = [f"- {what}: {where}" for what, where in UNSOURCED]
    lines = [
        "# The shipped model's card",
        "",
        "Written by `model/reports/model_card.py` (`make model-card`) from committed records; do not edit by hand."
        ' The README\'s figures ("What the answers are worth today", between its model card markers) are written'
        " from the same numbers; its line on photos sent without a box is `aden box-finder report`'s"
        " ([boxes.md](boxes.md)).",
        "",
        *model_lines(facts),
        "",
        *figure_table(all_figures(runs), runs, evals),
        "",
        "## Not from committed records",
        "",
        "These README figures are still typed by hand, outside the generated block: their runs are not committed.",
        "",
        *unsourced,
    ]
    return "\n".join(lines) + "\n"


def render(evals: Path, checkpoint: Path, readme: str) -> tuple[str, str]:
    """The card and the README with its figures rewritten, from the runs in `evals` and the checkpoint's records."""
    runs = load_runs(evals)
    photos_path = record_path(checkpoint)
    photos = json.loads(photos_path.read_text()) if photos_path.is_file() else None
    facts = model_facts(portable(str(checkpoint.resolve())), read_metadata(checkpoint), photos)
    body = readme_body(runs, facts, boxes_block(readme))
    return card(runs, facts, portable(str(evals.resolve()))), splice_readme(readme, body)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evals", type=Path, default=EVALS)
    parser.add_argument("--checkpoint", type=Path, default=CHECKPOINT)
    parser.add_argument("--out", type=Path, default=CARD)
    parser.add_argument("--readme", type=Path, default=README)
    args = parser.parse_args(argv)
    card_text, readme_text = render(args.evals, args.checkpoint, args.readme.read_text())
    args.out.write_text(card_text)
    args.readme.write_text(readme_text)
    print(f"wrote {portable(str(args.out.resolve()))} and {portable(str(args.readme.resolve()))}'s figures")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
