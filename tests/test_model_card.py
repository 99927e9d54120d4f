"""docs/model_card.md and the README's figures come from the committed runs (issue 46, item 7): the card's figures
are the JSON's, and the committed README block and card are what the writer makes of the committed JSON, so a hand
edit or a run rewritten without `make model-card` fails here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from model.box_finder.report import README_END as BOXES_END
from model.box_finder.report import README_START as BOXES_START
from model.reports import model_card as mc

ROOT = Path(__file__).resolve().parents[1]

# Reliability bins: under 0.2 hold 40 images at 0.175 (1 + 6 right), at least 0.8 hold 40 at 0.9 (16 + 20).
BINS = [
    {"lower": 0.0, "upper": 0.1, "count": 10, "accuracy": 0.1},
    {"lower": 0.1, "upper": 0.2, "count": 30, "accuracy": 0.2},
    {"lower": 0.2, "upper": 0.8, "count": 50, "accuracy": 0.5},
    {"lower": 0.8, "upper": 0.9, "count": 20, "accuracy": 0.8},
    {"lower": 0.9, "upper": 1.0, "count": 20, "accuracy": 1.0},
]


def _row(acc: float, sets: int, sym: float = 0.0, prior: float = 0.0) -> dict:
    return {"rot_acc@15": acc, "sym_rot_acc@15": sym, "prior_sym_rot_acc@15": prior, "sets": sets}


def _results(name: str, offset: float, ece: float) -> dict:
    """A run whose well-posed figure is 40 + offset (seen 45 + offset, unseen 25 + offset); symmetric 72.5 against
    the identity's 57.5, over 10 sequences (20 sets at N = 2, 2 orders)."""
    split = "test_seen" if name.endswith("test_seen") else "test"
    symmetric = "symmetric" in name
    seen = {
        "well-posed": {"2": _row(40 + offset, 6), "3": _row(50 + offset, 6)},
        "symmetric": {"2": _row(10, 10, 80, 70), "3": _row(10, 10, 90, 60)},
    }
    unseen = {
        "well-posed": {"2": _row(20 + offset, 2), "3": _row(30 + offset, 2)},
        "symmetric": {"2": _row(10, 10, 60, 50), "3": _row(10, 10, 60, 50)},
    }
    meta = {
        "command": f"aden evaluate --split {split} --out {name}.json",
        "hardware": f"machine of {name}",
        "orders": 2,
        "max_sequences": 24 if symmetric else 8,
        "n": [2, 3],
        "split": split,
        "symmetry_class": "symmetric" if symmetric else None,
        **({"boxes": "none"} if name.startswith("photos") else {}),
    }
    calibration = {"calibrated": {"temperature": 5.0, "images": 140, "top1": {"ece": ece, "bins": BINS}}}
    return {"symmetry": {"seen": seen, "unseen": unseen}, "calibration": calibration, "split": split, "meta": meta}


OFFSETS = {name: float(i) for i, name in enumerate(mc.RUNS)}  # each run its own figure: 40, 41, 42, ...


@pytest.fixture
def runs(tmp_path: Path) -> dict[str, dict]:
    for name, offset in OFFSETS.items():
        (tmp_path / f"{name}.json").write_text(json.dumps(_results(name, offset, ece=offset / 100)))
    return mc.load_runs(tmp_path)


FACTS = mc.model_facts(
    "model/weights/x.safetensors",
    {
        "config": json.dumps({"name": "cpu", "backbone": "mobilenet_v2", "image_size": 160, "num_hypotheses": 500}),
        "ranking": json.dumps({"ranking": "mm", "candidates": 40}),
        "train_steps": "1234",
        "train_hours": "3.456",
        "temperature": "5.0",
        "frozen_stem_blocks": "14",
        "recipe": json.dumps({"command": "aden train --steps 300 --lr 1e-4 --lr-schedule cosine"}),
    },
    None,
)


def test_the_cards_figures_are_the_runs(runs):
    figs = {key: fig.value for key, fig in mc.all_figures(runs).items()}
    at = OFFSETS
    assert figs["held-out"] == pytest.approx(40 + at["shipped-test"])
    assert figs["held-out seen"] == pytest.approx(45 + at["shipped-test"])
    assert figs["held-out unseen"] == pytest.approx(25 + at["shipped-test"])
    assert figs["new sequences"] == pytest.approx(40 + at["shipped-test_seen"])
    assert figs["regression held-out"] == pytest.approx(40 + at["warmup-test"])
    assert figs["regression new sequences"] == pytest.approx(40 + at["warmup-test_seen"])
    assert figs["photos held-out"] == pytest.approx(40 + at["photos-test"])
    assert figs["symmetric held-out"] == pytest.approx(72.5)
    assert figs["identity held-out"] == pytest.approx(57.5)
    assert figs["symmetric held-out sequences"] == 10
    assert figs["ece held-out"] == pytest.approx(at["shipped-test"] / 100)
    assert figs["ece new sequences"] == pytest.approx(at["shipped-test_seen"] / 100)
    assert figs["accuracy low confidence"] == pytest.approx(17.5)
    assert figs["accuracy high confidence"] == pytest.approx(90.0)


def test_the_card_names_where_each_figure_was_measured(runs):
    text = mc.card(runs, FACTS)
    row = next(line for line in text.splitlines() if line.startswith("| photos alone, held-out objects, well-posed"))
    assert "| 46.0 % | held-out objects | photos only | first 8 sequences a category, 2 orders, N = 2..3 |" in row
    assert "| photos-test.json | machine of photos-test |" in row
    assert "- photos-test.json: `aden evaluate --split test --out photos-test.json`" in text
    assert "Trained 1234 steps, 3.46 hours in all" in text
    assert "its last 300 steps with a cosine" in text
    for what, _ in mc.UNSOURCED:  # what is not generated is said so
        assert what in text


def _readme(boxes_line: str) -> str:
    return "\n".join(
        [
            "# aden",
            mc.CARD_START,
            "- an old line, typed by hand: 12.3 %",
            BOXES_START,
            boxes_line,
            BOXES_END,
            "- another old line",
            mc.CARD_END,
            "- **`geometry=on`** stays as it is",
            "",
        ]
    )


def test_the_readme_lines_say_the_runs_figures_and_keep_the_boxes_block(runs):
    readme = _readme("- photos line, the box finder's own")
    body = mc.readme_body(runs, FACTS, mc.boxes_block(readme))
    text = mc.splice_readme(readme, body)
    assert "12.3 %" not in text
    assert "another old line" not in text
    assert text.startswith("# aden\n" + mc.CARD_START + "\n")
    assert text.endswith(mc.CARD_END + "\n- **`geometry=on`** stays as it is\n")
    assert f"{BOXES_START}\n- photos line, the box finder's own\n{BOXES_END}" in text
    assert "for 40.0 % of pairs (45.0 % in the training categories, 25.0 % in unseen ones), and 41.0 %" in text
    assert "against 42.0 % and 43.0 % for pose regression" in text
    assert "trained for 3.5 hours, its last 300 steps with the learning rate decayed" in text
    assert "the discriminator's top 40 hypotheses" in text
    assert "ECE 0.000 on held-out objects (mask boxes)" in text
    assert "right 17.5 % of the time" in text
    assert "72.5 % of pairs on 10 held-out sequences of symmetric objects, against 57.5 %" in text
    assert mc.splice_readme(text, body) == text  # rewriting it again changes nothing


def test_a_model_ranked_otherwise_needs_new_words_not_new_numbers(runs):
    with pytest.raises(ValueError, match="describes MM"):
        mc.readme_body(runs, {**FACTS, "ranking": "discriminator"}, mc.boxes_block(_readme("x")))


def test_a_readme_without_the_markers_is_refused():
    with pytest.raises(ValueError, match="model card"):
        mc.splice_readme("# aden\n", "body")


def test_the_committed_readme_and_card_are_the_writers():
    readme = (ROOT / "README.md").read_text()
    card, expected = mc.render(mc.EVALS, mc.CHECKPOINT, readme)
    assert readme == expected, "README.md's figures differ from the runs': run `make model-card`"
    assert (ROOT / "docs" / "model_card.md").read_text() == card, "docs/model_card.md is stale: `make model-card`"
