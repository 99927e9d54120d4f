"""The sloppy-box fine-tune's report (the step chosen on val) and its shipping (the chosen step's trained tensors,
with where they came from), on a toy run folder."""

from __future__ import annotations

import hashlib
import json

import pytest
import torch

from model.aden import ADen
from model.checkpoint import load_checkpoint, read_metadata, save_checkpoint, save_trained_checkpoint
from model.config import cpu
from tests.script_module import load_script


def _evaluation(well_posed: float) -> dict:
    return {
        "symmetry": {"seen": {"well-posed": {"2": {"sets": 10, "rot_acc@15": well_posed}}}},
        "boxes": {"iou_mean": 0.8},
        "calibration": {"calibrated": {"top1": {"ece": 0.1, "auroc": 0.8}}},
        "meta": {"boxes": "none", "command": "aden evaluate --boxes none ..."},
    }


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A run folder: the checkpoint it started from, one chunk's (step 500, better on val) and the two scores."""
    folder = tmp_path_factory.mktemp("finetune")
    torch.manual_seed(0)
    model = ADen(cpu().model)
    init = save_trained_checkpoint(folder / "init.safetensors", model, 14, {"train_hours": "2.0", "train_steps": "100"})
    with torch.no_grad():
        model.discriminator.score_mlp[-1].bias.add_(1.0)  # a trained head: not the init's
    save_checkpoint(
        folder / "step-500.safetensors",
        model,
        {"train_seconds": "1800", "recipe": json.dumps({"command": "aden train --lr 5e-5"}), "loss_config": "{}"},
    )
    (folder / "val-0.json").write_text(json.dumps(_evaluation(40.0)))
    (folder / "val-500.json").write_text(json.dumps(_evaluation(45.0)))
    return folder, init


def test_the_step_best_on_val_is_chosen_and_shipped_with_its_provenance(run, tmp_path):
    folder, init = run
    curve = tmp_path / "curve.json"
    assert load_script("finetune_sloppy_report").main(["--run", str(folder), "--json", str(curve)]) == 0
    figures = json.loads(curve.read_text())
    assert figures["chosen"]["step"] == 500
    (only,) = figures["runs"]
    assert only["lr"] == "5e-5"
    assert [p["chunk_seconds"] for p in only["points"]] == [0.0, 1800.0]
    out = tmp_path / "ship.safetensors"
    assert load_script("ship_sloppy").main(["--curve", str(curve), "--init", str(init), "--out", str(out)]) == 0
    meta = read_metadata(out)
    origin = json.loads(meta["fine_tuned_from"])
    assert origin["sha256"] == hashlib.sha256(init.read_bytes()).hexdigest()
    assert origin["steps"] == 500
    assert float(meta["train_hours"]) == pytest.approx(2.5)
    assert meta["train_steps"] == "600"
    shipped, trained = load_checkpoint(out).state_dict(), load_checkpoint(folder / "step-500.safetensors").state_dict()
    assert all(torch.equal(shipped[k], trained[k]) for k in trained)


def test_step_0_chosen_ships_nothing(run, tmp_path):
    folder, init = run
    curve = tmp_path / "curve.json"
    curve.write_text(
        json.dumps({"runs": [{"run": str(folder), "points": []}], "chosen": {"run": str(folder), "step": 0}})
    )
    with pytest.raises(SystemExit, match="step 0"):
        load_script("ship_sloppy").main(["--curve", str(curve), "--init", str(init), "--out", str(tmp_path / "x")])
