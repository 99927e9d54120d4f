"""Issue 16's stage 1 in small: the learning recipe must memorise a few sequences of one object (`make overfit`
is the full version). Slow: renders, caches the frozen backbone and trains two phases (about 10 minutes on 2 cores).
The first try, with half the sets of each phase, reached 19 % (the warm start had not left its plateau)."""

import json
import subprocess
import sys

import pytest

MODEL = '"feature_norm": true, "reference_concat": true'
SMOOTH = '"include_reference_image": false, "smooth_below_deg": 5.0, "smooth_below_translation": 0.05'
NEGATIVES = '"num_negatives": 128, "negatives": "noisy+clean", "negative_exclusion_deg": 10'
COMMON = ["--preset", "cpu", "--stem-blocks", "19", "--variants", "2", "--n-range", "2", "4", "--lr", "3e-4",
          "--bf16", "auto", "--checkpoint-every", "1000", "--workers", "1"]  # fmt: skip


def aden(*args):
    result = subprocess.run(
        [sys.executable, "-m", "model.cli", *map(str, args)], capture_output=True, text=True, timeout=900, check=False
    )
    assert result.returncode == 0, result.stderr[-3000:]


@pytest.mark.slow
def test_the_recipe_memorises_five_sequences_of_the_duck(tmp_path):
    data, cache = tmp_path / "duck", tmp_path / "stem.safetensors"
    aden("render", data, "--look", "v1", "--objects", "duck", "--sequences-per-object", 6, "--frames", 8,
         "--seed", 0, "--workers", 2, "--no-progress")  # fmt: skip
    aden("train", "--data", data, "--out", tmp_path / "warmup", *COMMON, "--cache", cache, "--steps", 800,
         "--batch-size", 64, "--warmup-steps", 50, "--model", "{" + MODEL + ', "num_hypotheses": 1}',
         "--loss", '{"objective": "regression", ' + SMOOTH + "}")  # fmt: skip
    aden("train", "--data", data, "--out", tmp_path / "aden", *COMMON, "--cache", cache, "--steps", 800,
         "--batch-size", 16, "--warmup-steps", 50, "--lr-schedule", "cosine", "--model", "{" + MODEL + "}",
         "--init", tmp_path / "warmup" / "checkpoint.safetensors",
         "--loss", "{" + SMOOTH + ", " + NEGATIVES + "}")  # fmt: skip
    out = tmp_path / "eval-train.json"
    aden("evaluate", "--data", data, "--split", "train", "--checkpoint", tmp_path / "aden" / "checkpoint.safetensors",
         "--n", 2, 3, 4, "--orders", 2, "--out", out)  # fmt: skip
    seen = json.loads(out.read_text())["seen"]
    top1 = sum(row["rot_acc@15"] for row in seen.values()) / len(seen)
    prior = sum(row["prior_rot_acc@15"] for row in seen.values()) / len(seen)
    assert top1 >= 60.0, f"top-1 Acc@15 on the training sequences {top1:.1f} % (prior {prior:.1f} %)"
    assert top1 >= 3 * prior
