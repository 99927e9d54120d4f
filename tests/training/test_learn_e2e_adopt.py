"""scripts/learn_e2e.py `adopt`: a follow-up's checkpoint becomes the run's next point, its steps and hours counted."""

from __future__ import annotations

import json

import torch

from model.aden import ADen
from model.checkpoint import load_checkpoint, read_metadata, save_checkpoint
from model.config import cpu
from model.training.long_run import Ledger
from tests.script_module import load_script


def test_an_adopted_checkpoint_is_scored_counted_and_becomes_the_runs(tmp_path, monkeypatch):
    learn_e2e = load_script("learn_e2e")
    torch.manual_seed(0)
    model = ADen(cpu().model)
    torch.nn.init.normal_(model.generator.queries.weight)  # trained: not the initial weights
    trained = save_checkpoint(tmp_path / "arm.safetensors", model, {"train_steps": "50", "recipe": "aden train …"})
    ledger = Ledger(phase="done", steps={"warmup": 10, "aden": 100}, seconds={"warmup": 3600.0, "aden": 3600.0})
    args = learn_e2e.build_parser().parse_args(
        ["--checkpoint", str(tmp_path / "run.safetensors"), "--ledger", str(tmp_path / "ledger.json"),
         "--doc", str(tmp_path / "learning.md"), "--no-commit", "--work", str(tmp_path / "work")]
    )  # fmt: skip
    (tmp_path / "learning.md").write_text("# Learning\n")
    scored = []

    def fake_evaluate(args, checkpoint, split, step, phase):  # the real one runs `aden evaluate` for minutes
        scored.append((checkpoint, split, step, phase))
        return {"well-posed": 40.0 if split == "val" else 38.0}

    monkeypatch.setattr(learn_e2e, "evaluate", fake_evaluate)
    point = learn_e2e.adopt(args, ledger, trained, "xfeat-cooldown", 50, 1800.0, "the run adopts the arm")
    assert scored == [(trained, "val", 150, "xfeat-cooldown"), (trained, "train", 150, "xfeat-cooldown")]
    assert (point.step, point.train_hours, point.val, point.train) == (
        150,
        2.5,
        {"well-posed": 40.0},
        {"well-posed": 38.0},
    )
    meta = read_metadata(args.checkpoint)
    assert (meta["phase"], meta["train_steps"], meta["train_hours"], meta["recipe"]) == (
        "xfeat-cooldown", "150", "2.500", "aden train …"
    )  # fmt: skip
    assert torch.equal(load_checkpoint(args.checkpoint).generator.queries.weight, model.generator.queries.weight)
    saved = json.loads(args.ledger.read_text())
    assert saved["steps"]["xfeat-cooldown"] == 50
    assert saved["events"][-1].endswith("the run adopts the arm")
    doc = args.doc.read_text()
    assert "| xfeat-cooldown | 150 | 2.50 | 40.0 |" in doc
    assert "the run adopts the arm" in doc
