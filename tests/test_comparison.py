"""docs/benchmark.md's comparison: methods named from their checkpoints, the bar checked from the numbers."""

import json

import pytest
import torch

from model.aden import ADen
from model.checkpoint import load_checkpoint, save_checkpoint
from model.config import LossConfig, tiny
from model.evaluation.comparison import (
    ablation_table,
    bar_checks,
    comparison_table,
    fine_tuned_from,
    method_name,
    sample_efficiency_plot,
)
from model.evaluation.report import benchmark_markdown


def checkpoint(tmp_path, name, loss: LossConfig, num_hypotheses=8, init=None):
    torch.manual_seed(0)
    model = ADen(tiny().model.replace(num_hypotheses=num_hypotheses))
    command = f"aden train --out {name}" + (f" --init {init}" if init else "")
    meta = {"loss_config": json.dumps(loss.__dict__), "recipe": json.dumps({"command": command}), "train_steps": "10"}
    return str(save_checkpoint(tmp_path / f"{name}.safetensors", model, meta))


def results(path, hypotheses, acc5, acc15, head_ms=1.0):
    others = dict.fromkeys(("rot_acc@10", "rot_acc@30", "cc_acc@0.1", "cc_acc@0.2"), 50.0)
    row = {"rot_acc@5": acc5, "rot_acc@15": acc15, **others, "categories": 1, "sets": 5}
    return {
        "seen": {"2": row, "3": {**row, "rot_acc@5": acc5 + 2}},
        "unseen": {"2": row},
        "head_ms_per_set": head_ms,
        "meta": {"checkpoint": path, "hypotheses": hypotheses, "ranking": "discriminator", "max_sequences": None},
    }


@pytest.fixture
def runs(tmp_path):
    aden = checkpoint(tmp_path, "aden", LossConfig(negatives="noisy+clean"), num_hypotheses=500)
    regression = checkpoint(tmp_path, "regression", LossConfig(objective="regression"), num_hypotheses=1)
    grid = checkpoint(tmp_path, "grid", LossConfig(negatives="random"))
    return [
        results(aden, "generator", 30.0, 60.0, head_ms=2.0),
        results(aden, "generator:50", 10.0, 40.0, head_ms=0.5),
        results(regression, "generator", 20.0, 70.0),
        results(grid, "grid:500", 5.0, 20.0, head_ms=3.0),
        results(grid, "grid:50000", 35.0, 65.0, head_ms=300.0),
    ]


def test_methods_are_named_from_their_checkpoints(runs):
    names = [method_name(r) for r in runs]
    assert names[0] == "ADen M=500 (noisy+clean negatives, discriminator ranking)"
    assert names[1].startswith("ADen M=50 ")
    assert names[2] == "pose regression"
    assert names[3] == "grid 500 (random 500 negatives)"
    assert names[4] == "grid 50,000 (random 500 negatives)"


def test_training_ablations_are_named_by_the_setting_they_change_and_tabled_apart(runs, tmp_path):
    def fine_tuned(name, loss, ranking="discriminator"):
        run = results(checkpoint(tmp_path, name, loss, init="runs/cpu-v1/checkpoint.safetensors"), "generator", 1, 2)
        run["meta"]["ranking"] = ranking
        return run

    ablations = [
        fine_tuned("control", LossConfig()),
        fine_tuned("top10", LossConfig(generator_topk=10)),
        fine_tuned("all", LossConfig(generator_topk=None)),
        fine_tuned("random", LossConfig(negatives="random", num_random_negatives=5000)),
        fine_tuned("kde", LossConfig(objective="kde"), ranking="kde"),
    ]
    assert [method_name(r) for r in ablations] == [
        "ADen M=8 (noisy negatives, discriminator ranking)",
        "ADen M=8 (generator loss on top-10, noisy negatives, discriminator ranking)",
        "ADen M=8 (generator loss on all, noisy negatives, discriminator ranking)",
        "ADen M=8 (random 5,000 negatives, discriminator ranking)",
        "KDE objective M=8 (kde ranking)",
    ]
    everything = runs + ablations
    assert len(comparison_table(everything)) == 2 + len(runs)  # header, rule, the methods trained from ImageNet
    table = ablation_table(everything)
    assert len(table) == 2 + len(ablations)
    assert "| ADen M=8 (generator loss on top-10, noisy negatives, discriminator ranking) | " in table[3]
    assert (
        "| `runs/cpu-v1/checkpoint.safetensors` | 10 | 2.0 | 2.0 | 1.0 | 2.0 | all test sequences; mask boxes |"
        in table[3]
    )
    text = benchmark_markdown(everything, {"train_steps": "10", "recipe": "r"}, None)
    assert "## Training ablations" in text
    assert "## KDE objective" not in text  # no full tables for the ablations


def test_a_long_runs_checkpoint_continued_with_init_is_the_run_not_an_ablation(tmp_path):
    from model.checkpoint import read_metadata

    path = checkpoint(tmp_path, "adopted", LossConfig(), init="e2e/xfeat-ab/control/checkpoint.safetensors")
    run = results(path, "generator", 1, 2)
    assert fine_tuned_from(run) is not None  # without the run's phase: a fine-tuning ablation
    meta = {**read_metadata(path), "phase": "control-cooldown"}
    save_checkpoint(path, load_checkpoint(path), {k: v for k, v in meta.items() if k not in ("format", "config")})
    assert fine_tuned_from(run) is None
    assert len(comparison_table([run])) == 3  # in the methods table


def test_a_checkpoint_with_spatial_pooling_is_named_as_such(tmp_path):
    from model.config import cpu

    def mobilenet(name, pooling):
        model = ADen(cpu().model.replace(pretrained_backbone=False, pooling=pooling))
        meta = {"loss_config": json.dumps(LossConfig().__dict__)}
        return str(save_checkpoint(tmp_path / f"{name}.safetensors", model, meta))

    mean = results(mobilenet("mean", "mean"), "generator", 1.0, 2.0)
    spatial = results(mobilenet("spatial", "spatial"), "generator", 1.0, 2.0)
    assert method_name(mean) == "ADen M=500 (noisy negatives, discriminator ranking)"
    assert method_name(spatial) == "ADen M=500 (noisy negatives, discriminator ranking), spatial pooling"


def test_the_table_averages_over_n_and_the_bar_is_judged_from_the_numbers(runs):
    table = comparison_table(runs)
    assert "| ADen M=500 (noisy+clean negatives, discriminator ranking) | 2.0 | 31.0 | 60.0 | 30.0 | 60.0 |" in table[2]
    checks = "\n".join(bar_checks(runs))
    assert "ADen beats pose regression, seen rot_acc@5, mask boxes: 31.0 vs 21.0: met." in checks
    assert "ADen beats pose regression, seen rot_acc@15, mask boxes: 60.0 vs 70.0: NOT met." in checks
    assert "ADen beats the 500-rotation grid, unseen rot_acc@5, mask boxes: 30.0 vs 5.0: met." in checks
    assert "the 50k grid, seen Acc@5, mask boxes: 31.0 vs 36.0: NOT met." in checks


def test_the_report_holds_the_comparison_and_the_plot_is_drawn(runs, tmp_path):
    plot = tmp_path / "sample_efficiency.png"
    assert sample_efficiency_plot(runs, plot)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = benchmark_markdown(runs, {"train_steps": "10", "recipe": "r"}, None, "sample_efficiency.png")
    assert "## Methods compared" in text
    assert "aden train --out regression" in text  # each method's own training recipe
    assert "![accuracy and head time against hypotheses](sample_efficiency.png)" in text
    assert "## pose regression" in text  # the full tables of complete runs only
    assert "## grid 500" not in text
    # Every figure names its box mode; these runs record none (as before --boxes): the mask box. The comparison's
    # rows and the bar in their lines, each full table (ADen's and pose regression's) in its section.
    assert "| all test sequences; mask boxes |" in text
    assert "ADen beats pose regression, seen rot_acc@5, mask boxes: " in text
    assert text.count("Crops drawn around: the mask box.") == 2


def test_no_plot_without_two_points_on_a_curve(runs, tmp_path):
    assert not sample_efficiency_plot(runs[:1] + runs[2:4], tmp_path / "p.png")


def test_a_baseline_on_other_test_sequences_is_not_compared(runs):
    runs[2]["meta"]["max_sequences"] = 2  # regression scored on a subset, ADen on every sequence
    checks = "\n".join(bar_checks(runs))
    assert "ADen against pose regression: not evaluated on the same test sequences." in checks
    assert "ADen beats the 500-rotation grid" in checks


def test_photos_only_comes_first_and_the_bar_compares_each_box_mode_with_its_own(runs):
    photos = {**runs[0], "seen": {"2": {**runs[0]["seen"]["2"], "rot_acc@5": 1.0}}}
    photos["meta"] = {**runs[0]["meta"], "boxes": "none"}  # the same model, on photos alone: worse
    checks = "\n".join(bar_checks([photos, *runs]))
    # The mask-box run's, not the photos' 1.0:
    assert "ADen beats pose regression, seen rot_acc@5, mask boxes: 31.0 vs 21.0: met." in checks
    assert "| ADen M=500 (noisy+clean negatives, discriminator ranking) | 2.0 | 1.0 |" in comparison_table([photos])[2]
    assert comparison_table([photos])[2].endswith("all test sequences; photos only |")


def test_the_aden_curve_holds_only_the_first_model_ranked_by_its_discriminator(runs, tmp_path):
    kde = {**runs[0], "meta": {**runs[0]["meta"], "ranking": "kde"}}
    assert sample_efficiency_plot([*runs, kde], tmp_path / "a.png")
    # Without the subset run, ADen's curve has one point; a KDE run at M = 500 must not make it a curve.
    assert sample_efficiency_plot([runs[0], kde, runs[3], runs[4]], tmp_path / "b.png")  # the grid's two points
    assert not sample_efficiency_plot([runs[0], kde], tmp_path / "c.png")


def test_curves_split_by_test_set_and_a_model_with_another_m_is_a_point_of_its_own(runs, tmp_path):
    from model.evaluation.comparison import sample_efficiency_curves

    bigger = results(checkpoint(tmp_path, "m1000", LossConfig(), num_hypotheses=1000), "generator", 1, 7.0)
    same_m = results(checkpoint(tmp_path, "topk", LossConfig(generator_topk=10), num_hypotheses=500), "generator", 1, 9)
    slice_grid = {**runs[3], "meta": {**runs[3]["meta"], "max_sequences": 1, "orders": 1}}
    from model.config import cpu

    spatial = ADen(cpu().model.replace(pretrained_backbone=False, pooling="spatial", num_hypotheses=1))
    meta = {"loss_config": json.dumps(LossConfig(objective="regression").__dict__)}
    regression = str(save_checkpoint(tmp_path / "regression-spatial.safetensors", spatial, meta))
    spatial_regression = results(regression, "generator", 1, 2)
    assert method_name(spatial_regression) == "pose regression, spatial pooling"  # no curve: one hypothesis
    curves = sample_efficiency_curves([*runs, bigger, same_m, slice_grid, spatial_regression])
    assert curves["ADen (generated), all test sequences; mask boxes"] == [(50, 40.0, 0.5), (500, 60.0, 2.0)]
    assert curves["grid (super-Fibonacci), all test sequences; mask boxes"] == [(500, 20.0, 3.0), (50000, 65.0, 300.0)]
    assert curves["grid (super-Fibonacci), first 1 per category, 1 order; mask boxes"] == [(500, 20.0, 3.0)]
    (own,) = [
        label
        for label in curves
        if label.startswith("ADen ") and label != "ADen (generated), all test sequences; mask boxes"
    ]
    assert curves[own] == [(1000, 7.0, 1.0)]  # the M = 500 ablation is not drawn


def test_the_served_ranking_is_compared_split_by_split_with_the_classes_of_data_v2(runs):
    def v2(run, split, well_posed, symmetric, prior, ranking="mm", candidates=50):
        row = {"rot_acc@15": well_posed, "sym_rot_acc@15": symmetric, "prior_sym_rot_acc@15": prior, "sets": 4}
        classes = {"well-posed": {"2": row}, "symmetric": {"2": row}}
        meta = {**run["meta"], "split": split, "ranking": ranking, "candidates": candidates}
        return {**run, "symmetry": {"seen": classes}, "meta": meta}

    aden, regression = runs[0], runs[2]
    served = [v2(aden, "test", 40.0, 90.0, 80.0), v2(aden, "test_seen", 45.0, 90.0, 80.0)]
    baselines = [v2(regression, "test", 35.0, 85.0, 80.0, "discriminator", None)]
    baselines.append(v2(regression, "test_seen", 50.0, 85.0, 80.0, "discriminator", None))
    paper = v2(aden, "test", 30.0, 80.0, 80.0, "discriminator", None)  # the same model, not the served ranking
    table = comparison_table([*served, paper, *baselines])
    assert "(noisy+clean negatives, mm ranking at 50 candidates)" in table[2]
    assert table[3].endswith("| new sequences of training objects: all test sequences; mask boxes |")
    assert "| 40.0 | 90.0 (80.0) |" in table[2]
    checks = "\n".join(bar_checks([*served, paper, *baselines]))
    # The served model (the first run's ranking) against each baseline on the same split: the regression's
    # test_seen run is judged against the served test_seen run, not the held-out one.
    assert "ADen beats pose regression, seen rot_acc@5, mask boxes: 31.0 vs 21.0: met." in checks
    assert (
        "ADen beats pose regression on new sequences of training objects, seen rot_acc@5, mask boxes: 31.0 vs 21.0"
        in checks
    )
    assert checks.count("ADen beats pose regression") == 2 * 2 * 2  # 2 splits x seen/unseen x Acc@5/15


def test_a_run_of_one_symmetry_class_scored_other_sets(runs):
    symmetric = {**runs[2], "meta": {**runs[2]["meta"], "symmetry_class": "symmetric"}}
    checks = "\n".join(bar_checks([runs[0], symmetric, {**runs[0], "meta": symmetric["meta"] | runs[0]["meta"]}]))
    assert "ADen against pose regression: not evaluated on the same test sequences." in checks  # not by the bar
    assert "symmetric objects' sequences only, all of them" in comparison_table([runs[0], symmetric])[3]
