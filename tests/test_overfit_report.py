"""model/reports/overfit.py: `make overfit`'s verdict, and the Stage 1 section it writes into a page it keeps."""

from __future__ import annotations

import json
import subprocess
import sys

import torch
from safetensors.torch import save_file

from model.checkpoint import FORMAT
from tests.script_module import ROOT

PAGE = "# Learning\n\nIntro.\n\n## Stage 1: old\n\nold table\n\n## Stage 2: kept\n\nstage 2 table\n"


def _evaluation(split: str, top1: float, prior: float = 1.0) -> dict:
    row = {"rot_acc@15": top1, "prior_rot_acc@15": prior, "best_of_m_acc@15": 100.0, "sets": 95}
    meta = {"split": split, "command": f"aden evaluate --split {split}", "seconds": 9.0}
    return {"seen": {str(n): dict(row) for n in range(2, 9)}, "meta": meta}


def _run_dir(tmp_path, train_top1: float):
    run = tmp_path / "overfit"
    run.mkdir()
    warmup = tmp_path / "overfit-warmup"
    warmup.mkdir()
    (warmup / "train_config.json").write_text(json.dumps({"bf16": True}))  # what --bf16 auto resolved to
    (run / "train_config.json").write_text(json.dumps({"bf16": False}))
    recipe = json.dumps(
        {"command": f"aden train --data data/overfit-duck --steps 1200 --init {warmup}/checkpoint.safetensors"}
    )
    save_file({"w": torch.zeros(1)}, str(run / "checkpoint.safetensors"),
              metadata={"format": FORMAT, "recipe": recipe, "train_steps": "1200", "train_seconds": "700"})  # fmt: skip
    (run / "eval-train.json").write_text(json.dumps(_evaluation("train", train_top1)))
    (run / "eval-test.json").write_text(json.dumps(_evaluation("test", 20.0)))
    page = tmp_path / "learning.md"
    page.write_text(PAGE)
    return run, page


def _report(run, page):
    command = [sys.executable, "-m", "model.reports.overfit", "--run", str(run), "--markdown", str(page)]
    return subprocess.run([*command, "--min-train-top1", "90"], cwd=ROOT, capture_output=True, text=True, check=False)


def test_a_memorised_training_split_passes_and_replaces_only_the_stage_1_section(tmp_path):
    run, page = _run_dir(tmp_path, 98.0)
    result = _report(run, page)
    assert result.returncode == 0, result.stderr
    assert "train top-1 Acc@15 98.0 % (prior 1.0 %, best-of-M 100.0 %) against the bar of 90 %: passed" in result.stdout
    text = page.read_text()
    assert "old table" not in text
    assert "## Stage 1: overfit one object" in text
    assert "| train: seen categories | 665 | 1.0 | 100.0 | **98.0** |" in text
    assert "| test: seen categories | 665 | 1.0 | 100.0 | **20.0** |" in text
    assert "Model: `aden train --data data/overfit-duck --steps 1200 --init " in text
    assert "Trained in: warm start bf16 autocast, ADen fp32 (`--bf16 auto`" in text
    assert text.index("Intro.") < text.index("## Stage 1") < text.index("## Stage 2: kept\n\nstage 2 table")


def test_a_split_below_the_bar_fails_and_the_page_says_so(tmp_path):
    run, page = _run_dir(tmp_path, 60.0)
    result = _report(run, page)
    assert result.returncode == 1
    assert "against the bar of 90 %: FAILED" in result.stdout
    assert "Verdict: train top-1 Acc@15 60.0 %" in page.read_text()
