"""experiments/xfeat_ab.py: its two arms are learn-e2e's ADen recipe, and they differ by the matcher's map alone."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest
import torch

from tests.script_module import load_experiment


def test_the_arms_share_the_runs_recipe_and_differ_by_the_matcher_alone(tmp_path):
    study = load_experiment("xfeat_ab")
    args = argparse.Namespace(
        data=Path("d"), cache=Path("stem"), matcher_cache=Path("xfeat"), work=tmp_path, steps=1500
    )
    control, xfeat = study.arm_command(args, "control"), study.arm_command(args, "xfeat")
    recipe = study.RECIPES["aden"]
    assert " ".join(recipe[2:]) in " ".join(control)  # the loss, batch, lr and warmup of the run's ADen phase
    assert control[control.index("--steps") + 1] == "1500"
    assert control[control.index("--init") + 1] == str(tmp_path / "init.safetensors")
    assert "--resume" not in control
    assert "--matcher-cache" not in control
    model = json.loads(xfeat[xfeat.index("--model") + 1])
    assert model == {**json.loads(recipe[1]), "matcher_features": "xfeat"}
    assert xfeat[xfeat.index("--matcher-cache") + 1] == "xfeat"
    rest = [w for w in xfeat if w not in (xfeat[xfeat.index("--model") + 1], "--matcher-cache", "xfeat")]
    same = [w for w in control if w != control[control.index("--model") + 1]]
    assert rest == [str(tmp_path / "xfeat") if w == str(tmp_path / "control") else w for w in same]
    (tmp_path / "xfeat").mkdir()
    (tmp_path / "xfeat" / "state.pt").write_bytes(b"")
    assert study.arm_command(args, "xfeat")[-1] == "--resume"  # a later stretch continues the arm


def _args(tmp_path, **overrides):
    values = {"data": Path("d"), "cache": Path("stem"), "matcher_cache": Path("xfeat"), "work": tmp_path}
    return argparse.Namespace(**{**values, "steps": 1500, "cooldown_steps": 750, "eval_sequences": 16, **overrides})


def test_the_cooldown_continues_each_arm_from_its_checkpoint_with_the_rate_decayed(tmp_path):
    study = load_experiment("xfeat_ab")
    args = _args(tmp_path)
    for arm in study.ARMS:
        arm_run, cooldown = study.arm_command(args, arm), study.cooldown_command(args, arm)
        assert cooldown[cooldown.index("--init") + 1] == str(tmp_path / arm / "checkpoint.safetensors")
        assert cooldown[cooldown.index("--steps") + 1] == "750"
        assert cooldown[cooldown.index("--out") + 1] == str(tmp_path / f"{arm}-cooldown750-from1500")
        assert cooldown[-2:] == ["--lr-schedule", "cosine"]
        changed = {"--init", "--steps", "--out"}
        skip = {cooldown.index(flag) + 1 for flag in changed}
        same = [w for i, w in enumerate(cooldown[:-2]) if i not in skip]
        skip = {arm_run.index(flag) + 1 for flag in changed}
        assert same == [w for i, w in enumerate(arm_run) if i not in skip]  # the recipe and the matcher unchanged


def test_a_checkpoint_at_another_step_than_asked_is_refused(tmp_path):
    from safetensors.torch import save_file

    from model.checkpoint import FORMAT

    study = load_experiment("xfeat_ab")
    args = _args(tmp_path, cooldown_steps=0)
    for arm, steps in (("control", "1500"), ("xfeat", "1250")):
        (tmp_path / arm).mkdir()
        save_file(
            {"w": torch.zeros(1)},
            str(tmp_path / arm / "checkpoint.safetensors"),
            {"format": FORMAT, "train_steps": steps},
        )
    with pytest.raises(SystemExit, match="at step 1250, not 1500"):
        study.checkpoints(args)


def test_earlier_readings_are_kept_and_a_repeated_one_is_replaced(tmp_path):
    study = load_experiment("xfeat_ab")
    first = {"arms": {"control": {"steps": 1000, "mm": 1}, "xfeat": {"steps": 1000, "mm": 2}}}
    later = [
        {"arm": "xfeat", "stage": "constant", "steps": 1500, "eval_sequences": 16, "mm": 3},
        {"arm": "control", "stage": "constant", "steps": 1500, "eval_sequences": 16, "mm": 4},
    ]
    rows = study.merged(first, later)
    assert [(r["arm"], r["steps"], r["eval_sequences"], r["mm"]) for r in rows] == [
        ("control", 1000, 4, 1), ("xfeat", 1000, 4, 2), ("control", 1500, 16, 4), ("xfeat", 1500, 16, 3),
    ]  # fmt: skip
    again = [{**later[0], "mm": 5}]
    rows = study.merged({"readings": rows}, again)
    assert len(rows) == 4
    assert rows[-1]["mm"] == 5


def test_a_reference_checkpoint_of_the_run_counts_its_steps_from_the_arms_start(tmp_path):
    from safetensors.torch import save_file

    from model.checkpoint import FORMAT

    study = load_experiment("xfeat_ab")
    paths = {"init": tmp_path / "init.safetensors", "control": tmp_path / "control" / "checkpoint.safetensors"}
    paths["xfeat"], paths["shipped"] = tmp_path / "xfeat" / "checkpoint.safetensors", tmp_path / "shipped.safetensors"
    for name, steps in (("init", "8184"), ("control", "1500"), ("xfeat", "1500"), ("shipped", "7585")):
        paths[name].parent.mkdir(exist_ok=True)
        save_file({"w": torch.zeros(1)}, str(paths[name]), {"format": FORMAT, "train_steps": steps})
    args = _args(tmp_path, cooldown_steps=0, reference=[f"shipped={paths['shipped']}"])
    found = study.checkpoints(args)
    assert found[("shipped", "reference")] == (paths["shipped"], -599)
    assert found[("control", "constant")] == (paths["control"], 1500)
