"""`aden train` -> `aden evaluate` -> `aden report` as a user chains them, on the CO3D fixture."""

import json

import pytest
from safetensors.torch import load_file

from model.cli import main
from model.portable_paths import portable, resolved
from tests.data.co3d_fixture import write_fixture


def aden(*args):
    # In this process, as tests/data/test_render_cli.py runs `aden render`: six commands, each a torch import less.
    assert main(list(map(str, args))) in (0, None)


def test_train_evaluate_report(tmp_path):
    root = write_fixture(tmp_path / "co3d")
    run = tmp_path / "run"
    aden("train", "--data", root, "--out", run, "--preset", "tiny", "--steps", 3, "--batch-size", 1,
         "--n-range", 2, 4, "--workers", 0, "--bf16", "off")  # fmt: skip
    checkpoint = run / "checkpoint.safetensors"
    assert checkpoint.is_file()
    results_path = tmp_path / "eval" / "results.json"
    aden("evaluate", "--data", root, "--checkpoint", checkpoint, "--n", 2, 3, "--out", results_path)
    results = json.loads(results_path.read_text())
    assert set(results["seen"]) == {"2", "3"}
    assert results["meta"]["checkpoint"] == portable(str(checkpoint))  # recorded as it holds on any machine
    assert resolved(results["meta"]["checkpoint"]) == checkpoint
    assert results["meta"]["trained"] == {"train_steps": "3", "objective": "aden"}  # which state of a replaced path
    table = results_path.with_suffix(".md").read_text()
    main_table, by_symmetry = table.split("### seen categories, unlabelled objects", 1)  # the fixture has no labels
    assert main_table.count("| rot_acc@") == 4
    assert "| prior_rot_acc@15 |" in by_symmetry  # the prior, reported for each split
    assert "| top5_acc@15 |" in results_path.with_suffix(".md").read_text()
    report = tmp_path / "benchmark.md"
    aden("report", results_path, "--out", report)
    text = report.read_text()
    assert "aden train --data" in text  # the training recipe, read from the checkpoint
    assert "| cc_acc@0.2 |" in text
    # Fine-tuning from that checkpoint with another objective; then the grid baseline on the same harness.
    tuned = tmp_path / "tuned"
    aden("train", "--data", root, "--out", tuned, "--preset", "tiny", "--steps", 1, "--batch-size", 1,
         "--n-range", 2, 4, "--workers", 0, "--bf16", "off", "--init", checkpoint,
         "--loss", '{"negatives": "noisy+clean"}')  # fmt: skip
    before, after = load_file(checkpoint), load_file(tuned / "checkpoint.safetensors")
    assert before.keys() == after.keys()
    # One Adam step (lr 1e-4) moves each weight by about 1e-4: fine-tuned, not re-initialised.
    step = (after["generator.queries.weight"] - before["generator.queries.weight"]).abs().max()
    assert 0 < step < 1e-3
    # Growing M: the checkpoint's 64 queries, then 32 fresh ones.
    grown = tmp_path / "grown"
    aden("train", "--data", root, "--out", grown, "--preset", "tiny", "--steps", 1, "--batch-size", 1,
         "--n-range", 2, 4, "--workers", 0, "--bf16", "off", "--init", checkpoint,
         "--model", '{"num_hypotheses": 96}')  # fmt: skip
    queries = load_file(grown / "checkpoint.safetensors")["generator.queries.weight"]
    assert queries.shape[0] == 96
    assert (queries[:64] - before["generator.queries.weight"]).abs().max() < 1e-3
    assert (queries[64:] - before["generator.queries.weight"][:32]).abs().max() > 0.1  # not copies
    grid_results = tmp_path / "eval" / "grid.json"
    aden("evaluate", "--data", root, "--checkpoint", checkpoint, "--n", 2, "--grid", 200, "--max-sequences", 1,
         "--out", grid_results)  # fmt: skip
    assert json.loads(grid_results.read_text())["meta"]["hypotheses"] == "grid:200"


def test_bad_loss_override_is_refused_with_a_message(tmp_path, capsys):
    with pytest.raises(SystemExit) as refused:
        main(["train", "--data", str(write_fixture(tmp_path / "co3d")), "--out", str(tmp_path / "run"),
              "--preset", "tiny", "--loss", '{"generator_topk": 0}'])  # fmt: skip
    assert refused.value.code not in (0, None)
    assert "generator_topk" in str(refused.value.code) + capsys.readouterr().err
