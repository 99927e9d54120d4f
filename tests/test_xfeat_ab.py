"""scripts/xfeat_ab.py: its two arms are learn-e2e's ADen recipe, and they differ by the matcher's map alone."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tests.script_module import load_script


def test_the_arms_share_the_runs_recipe_and_differ_by_the_matcher_alone(tmp_path):
    study = load_script("xfeat_ab")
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
