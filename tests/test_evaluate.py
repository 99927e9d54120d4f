"""`aden evaluate`'s protocol: the memoised evaluation equals running every set end to end."""

import json
from types import SimpleNamespace

import pytest
import torch

from model.aden import ADen
from model.config import cpu
from model.data.co3d import CO3DDataset
from model.evaluation.evaluate import (
    HypothesisSource,
    anchored_pairs,
    category_splits,
    evaluate,
    evaluate_category,
)
from model.evaluation.metrics import camera_centre_errors, pairwise_rotation_errors
from model.evaluation.report import markdown_table
from model.grid_scoring import RotationGrid
from model.inference import PosePredictor
from tests.data.co3d_fixture import CATEGORY, write_fixture


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return write_fixture(tmp_path_factory.mktemp("co3d"))


@pytest.fixture(scope="module")
def predictor():
    torch.manual_seed(0)
    return PosePredictor(ADen(cpu().model.replace(pretrained_backbone=False, image_size=64, num_hypotheses=50)))


def test_memoised_evaluation_equals_sets_run_end_to_end(root, predictor):
    memoised = evaluate_category(predictor, root, CATEGORY, (2, 3, 5), num_orders=5)
    dataset = CO3DDataset(root, [CATEGORY], "test", 64, 5, num_orders=5)
    for n in (2, 3, 5):
        rotation, centre = [], []
        for s, orders in enumerate(dataset.orders):
            for order in orders:
                item = dataset.get_set(s, order[:n])
                poses = predictor.predict_prepared([(item["images"], item["crop_params"])], top_k=1)[0]
                r = torch.stack([p.best_rotation for p in poses])
                t = torch.stack([p.best_translation for p in poses])
                rotation.append(pairwise_rotation_errors(r, item["rotations"]))
                centre.append(camera_centre_errors(r, t, item["rotations"], item["translations"]))
        assert memoised[n]["sets"] == 5
        # The memoised path normalises ground truth in float64, the loader in float32: near 180 degrees the
        # angle is ill-conditioned and the two differ by up to ~0.03 degrees.
        assert torch.allclose(memoised[n]["rotation"], torch.cat(rotation), atol=0.05)
        assert torch.allclose(memoised[n]["centre"], torch.cat(centre), atol=1e-4)
        assert len(memoised[n]["rotation"]) == 5 * n * (n - 1)


def test_results_average_categories_and_render_as_a_table(root, predictor):
    results = evaluate(predictor, root, [CATEGORY], (2, 3), progress=False)
    # No dataset card: CO3D's split, toycat is seen.
    keys = {"per_category", "seen", "hypotheses", "head_ms_per_set", "split", "symmetry", "geometry", "by_gap"}
    keys |= {"rank_ms_per_set", "temperature", "calibration", "by_gap_backdrop", "by_gap_anchoring", "by_gap_answers"}
    keys |= {"ranking", "candidates", "boxes"}
    assert set(results) == keys
    assert results["boxes"]["mode"] == "mask"
    assert results["boxes"]["iou_mean"] == pytest.approx(1.0)
    assert results["hypotheses"] == "generator"
    assert results["geometry"] == "off"
    # The angle buckets partition the pairs of each class (pooled over N = 2, 3).
    for cls, buckets in results["by_gap"]["seen"].items():
        pairs = sum(b["pairs"] for b in buckets.values())
        assert pairs == sum(results["symmetry"]["seen"][cls][n]["sets"] * n * (n - 1) for n in (2, 3))
    # The fixture has no render.json: one backdrop, "unknown", holding every pair.
    (only,) = results["by_gap_backdrop"]["seen"].values()
    assert list(results["by_gap_backdrop"]["seen"]) == ["unknown"]
    assert sum(b["pairs"] for b in only.values()) == sum(
        results["per_category"][CATEGORY][n]["sets"] * n * (n - 1) for n in (2, 3)
    )
    assert results["head_ms_per_set"] > 0
    row = results["seen"][3]
    assert row["categories"] == 1
    assert row["rot_acc@15"] == results["per_category"][CATEGORY][3]["rot_acc@15"]
    assert row["cc_acc@0.2"] <= 100.0
    table = markdown_table(json.loads(json.dumps(results)))
    assert "| rot_acc@15 |" in table
    assert "N=3" in table


def test_the_calibration_record_counts_every_non_reference_image_at_each_temperature(root, predictor):
    plain = evaluate(predictor, root, [CATEGORY], (2, 3), progress=False)
    assert set(plain["calibration"]) == {"raw"}  # no temperature: the raw softmax only
    tempered = PosePredictor(predictor.model, temperature=3.0)
    results = evaluate(tempered, root, [CATEGORY], (2, 3), progress=False)
    assert results["temperature"] == 3.0
    assert set(results["calibration"]) == {"raw", "calibrated"}
    assert results["calibration"]["raw"] == plain["calibration"]["raw"]  # raw stays raw whatever the checkpoint says
    sets = results["per_category"][CATEGORY]
    images = sets[2]["sets"] * 1 + sets[3]["sets"] * 2
    for entry in results["calibration"].values():
        assert entry["images"] == images
        for key in ("top1", "mode"):
            assert sum(b["count"] for b in entry[key]["bins"]) == images
            assert 0 <= entry[key]["ece"] <= 1
            assert 0 <= entry[key]["mean_confidence"] <= 1
    calibrated, raw = results["calibration"]["calibrated"], results["calibration"]["raw"]
    assert calibrated["top1"]["accuracy"] == raw["top1"]["accuracy"]  # T never changes the top-1
    assert calibrated["top1"]["mean_confidence"] != raw["top1"]["mean_confidence"]
    assert "| calibrated | 3 |" in markdown_table(results)


@pytest.fixture
def many_random_hypotheses(tmp_path):
    """A checkpoint of M = 3000 random hypotheses: most images have one within 15 degrees of the truth, which the
    fit needs."""
    from model.checkpoint import save_checkpoint

    torch.manual_seed(1)
    model = ADen(cpu().model.replace(pretrained_backbone=False, image_size=64, num_hypotheses=3000))
    return save_checkpoint(tmp_path / "model.safetensors", model)


def test_calibrate_fits_stores_and_evaluate_draws_the_reliability_diagram(root, tmp_path, many_random_hypotheses):
    from model.checkpoint import read_metadata, read_temperature
    from model.cli import main

    source = many_random_hypotheses
    out = tmp_path / "calibrated.safetensors"
    common = ["--data", str(root), "--n", "2", "3", "--orders", "2"]
    assert main(["calibrate", *common, "--split", "test", "--checkpoint", str(source), "--out", str(out)]) == 0
    record = json.loads((tmp_path / "calibrated.calibration.json").read_text())
    assert read_temperature(out) == record["temperature"] > 0
    assert json.loads(read_metadata(out)["calibration"])["split"] == "test"
    assert record["nll_calibrated"] <= record["nll_raw"]
    assert record["images"] == 2 * (1 + 2)  # 1 test sequence x 2 orders x (1 + 2) non-reference images
    assert record["images_used"] >= 1
    plot = tmp_path / "reliability.png"
    argv = ["evaluate", *common, "--checkpoint", str(out), "--out", str(tmp_path / "eval.json"), "--reliability"]
    assert main([*argv, str(plot)]) == 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    evaluated = json.loads((tmp_path / "eval.json").read_text())
    assert evaluated["calibration"]["calibrated"]["temperature"] == record["temperature"]


def test_calibrate_stores_an_mm_ranking_that_evaluate_then_ranks_by(root, tmp_path, many_random_hypotheses):
    from model.checkpoint import RankingChoice, read_ranking, read_temperature
    from model.cli import main

    source, out = many_random_hypotheses, tmp_path / "mm.safetensors"
    common = ["--data", str(root), "--n", "2", "3", "--orders", "2"]
    argv = ["calibrate", *common, "--split", "test", "--checkpoint", str(source), "--out", str(out)]
    assert main([*argv, "--ranking", "mm", "--candidates", "50"]) == 0
    record = json.loads((tmp_path / "mm.calibration.json").read_text())
    assert (record["ranking"], record["candidates"]) == ("mm", 50)
    assert read_ranking(out) == RankingChoice("mm", 50)
    assert read_temperature(out) == record["temperature"] > 0  # the discriminator's, the probabilities' own
    assert main(["evaluate", *common, "--checkpoint", str(out), "--out", str(tmp_path / "eval.json")]) == 0
    evaluated = json.loads((tmp_path / "eval.json").read_text())
    assert (evaluated["meta"]["ranking"], evaluated["meta"]["candidates"]) == ("mm", 50)
    assert evaluated["calibration"]["calibrated"]["temperature"] == record["temperature"]
    grid = ["evaluate", *common, "--checkpoint", str(out), "--grid", "20", "--out", str(tmp_path / "grid.json")]
    assert main(grid) == 0  # a grid has no density of samples: its discriminator ranks it
    assert json.loads((tmp_path / "grid.json").read_text())["meta"]["ranking"] == "discriminator"
    argv[-1] = str(tmp_path / "other.safetensors")
    assert main([*argv, "--ranking", "discriminator"]) == 0
    assert read_ranking(tmp_path / "other.safetensors") is None
    with pytest.raises(SystemExit, match="candidates"):
        main([*argv, "--candidates", "5"])


def test_calibrate_photos_record_leaves_the_checkpoint_and_evaluate_serves_it(root, tmp_path, many_random_hypotheses):
    from model.cli import main
    from model.photos_temperature import read_photos_temperature

    source, fit = many_random_hypotheses, tmp_path / "fit.json"
    before = source.read_bytes()
    common = ["--data", str(root), "--n", "2", "3", "--orders", "2", "--split", "test", "--checkpoint", str(source)]
    assert main(["calibrate", *common, "--photos-record", "--json", str(fit)]) == 0
    assert source.read_bytes() == before
    record = json.loads(fit.read_text())
    assert record["boxes"] == "none"
    assert read_photos_temperature(source) == record["temperature"] > 0
    for boxes, calibrated in (("none", True), ("mask", False)):  # the checkpoint's own temperature is 1
        out = tmp_path / f"eval-{boxes}.json"
        assert main(["evaluate", *common, "--boxes", boxes, "--out", str(out)]) == 0
        evaluated = json.loads(out.read_text())["calibration"]
        assert ("calibrated" in evaluated) is calibrated
        if calibrated:
            assert evaluated["calibrated"]["temperature"] == record["temperature"]
    with pytest.raises(SystemExit, match="--boxes none"):
        main(["calibrate", *common, "--photos-record", "--boxes", "mask"])
    with pytest.raises(SystemExit, match="--out"):
        main(["calibrate", *common])
    with pytest.raises(SystemExit, match="ranked by"):
        main(["calibrate", *common, "--photos-record", "--ranking", "mm"])


def test_matches_alone_fall_back_to_the_identity_where_no_pair_is_trusted(root, predictor):
    pytest.importorskip("cv2")
    results = evaluate(predictor, root, [CATEGORY], (2, 3), progress=False, geometry="only")
    assert results["geometry"] == "only"
    row = results["seen"][3]
    # The toy renders are smooth blobs: SIFT finds no trusted pair, so every answer is the identity, the prior.
    assert row["rot_acc@15"] == row["prior_rot_acc@15"]
    guided = evaluate(predictor, root, [CATEGORY], (2, 3), progress=False, geometry="on")
    plain = evaluate(predictor, root, [CATEGORY], (2, 3), progress=False)
    assert guided["seen"][3]["rot_acc@15"] == plain["seen"][3]["rot_acc@15"]  # nothing to guide by: unchanged
    # No pair is trusted, so no pair of images is anchored: the whole split lands in "unanchored", and there the
    # matches alone are the identity and the guided answer the model's own.
    parts = guided["by_gap_anchoring"]["seen"]["unlabelled"]  # the toy objects carry no symmetry label
    assert not parts["anchored"]
    assert parts["unanchored"]
    for row in parts["unanchored"].values():
        assert row["both"] == row["model"]
    # By backdrop, every answer on the same pairs: averaging nothing is the identity too.
    answers = guided["by_gap_answers"]["seen"]
    assert answers
    for buckets in answers.values():
        for row in buckets.values():
            assert row["averaged"] == row["matches"]
            assert row["both"] == row["model"]


def test_anchored_pairs_are_those_whose_two_images_the_matches_tie_to_image_1():
    trusted = SimpleNamespace(trusted=True)
    untrusted = SimpleNamespace(trusted=False)
    # Ordered pairs of 3 images, row-major without the diagonal: (1,2) (1,3) (2,1) (2,3) (3,1) (3,2).
    assert anchored_pairs([None, trusted, untrusted]).tolist() == [True, False, True, False, False, False]
    assert anchored_pairs([None, trusted, trusted]).all()
    # A photo's evidence over every pair (model/multiview/evidence.py) anchors it; None (not reached) does not.
    reached = SimpleNamespace(rotation=None, pairs=())
    assert anchored_pairs([None, reached, None]).tolist() == [True, False, True, False, False, False]


def test_splits_come_from_the_dataset_card_when_there_is_one(tmp_path):
    card = {"categories": {"seen": ["mug"], "unseen (test split only)": ["ball"]}}
    (tmp_path / "dataset_card.json").write_text(json.dumps(card))
    assert category_splits(tmp_path, ["mug", "ball"]) == {"seen": ["mug"], "unseen": ["ball"]}
    assert category_splits(tmp_path / "elsewhere", ["book", "mug"]) == {"seen": ["mug"], "unseen": ["book"]}


def test_best_of_top_k_takes_the_nearest_of_the_ranked_hypotheses():
    from model.evaluation.evaluate import best_of_top_k_errors
    from model.geometry import quaternion_to_matrix
    from model.postprocess import ImagePoses, reference_poses

    def rot_z(deg):
        half = torch.deg2rad(torch.tensor(deg / 2))
        return quaternion_to_matrix(torch.stack([torch.tensor(0.0), torch.tensor(0.0), half.sin(), half.cos()]))

    # Image 2's truth is 90 degrees about z; its ranked hypotheses are off by 60, 3 and 170 degrees.
    hypotheses = torch.stack([rot_z(30), rot_z(93), rot_z(-80)])
    probabilities = torch.tensor([0.5, 0.3, 0.2])
    image = ImagePoses(hypotheses, torch.zeros(3, 4), torch.zeros(3, 3), probabilities, probabilities)
    errors = best_of_top_k_errors([reference_poses(), image], torch.stack([torch.eye(3), rot_z(90)]))
    assert errors.tolist() == pytest.approx([3.0], abs=1e-3)


def test_mode_figures_score_the_modes_up_to_the_objects_symmetry():
    from model.evaluation.evaluate import mode_figures
    from model.geometry import quaternion_to_matrix
    from model.modes import Modes
    from model.postprocess import ImagePoses, reference_poses

    def rot_z(deg):
        half = torch.deg2rad(torch.tensor(deg / 2))
        return quaternion_to_matrix(torch.stack([torch.tensor(0.0), torch.tensor(0.0), half.sin(), half.cos()]))

    # A 2-fold object about z (the camera's z here): image 2's truth is 40 degrees about z; its two modes sit at
    # 220 (the other right answer, 180 away) and 130 degrees (wrong), and it was flagged symmetric.
    rotations = torch.stack([rot_z(220), rot_z(130)])
    modes = Modes(
        rotations,
        torch.zeros(2, 4),
        torch.zeros(2, 3),
        torch.tensor([0.6, 0.4]),
        torch.zeros(2),
        torch.ones(2, dtype=torch.long),
    )
    probabilities = torch.tensor([0.6, 0.4])
    image = ImagePoses(
        rotations, torch.zeros(2, 4), torch.zeros(2, 3), probabilities, probabilities, modes=modes, symmetric=True
    )
    truth = torch.stack([torch.eye(3), rot_z(40)])
    axes = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    two_fold = {"kind": "k-fold", "order": 2, "axis": [0.0, 0.0, 1.0]}
    figures = mode_figures([reference_poses(), image], truth, two_fold, axes)
    assert figures["modes_sym"].tolist() == pytest.approx([0.0], abs=1e-3)
    assert figures["mode_coverage"].tolist() == [0.5]  # names 220, not 40
    assert figures["symmetric_flag"].tolist() == [1.0]
    plain = mode_figures([reference_poses(), image], truth, None, axes)  # read as well-posed: both modes miss
    assert plain["modes_sym"].tolist() == pytest.approx([90.0], abs=1e-3)
    assert plain["mode_coverage"].tolist() == [0.0]


def test_a_subset_of_the_generated_hypotheses_and_a_grid_are_evaluated_by_the_same_harness(root, predictor):
    features = torch.randn(2, 3, predictor.config.d_model)
    subset = HypothesisSource(num_hypotheses=10)(predictor.model, features)
    full = predictor.model.heads(features)
    assert torch.equal(subset["pred_rotations"], full["pred_rotations"][:, :, :10])
    assert torch.equal(subset["pred_logits"], full["pred_logits"][:, :, :10])
    first = evaluate(predictor, root, [CATEGORY], (2,), progress=False, source=HypothesisSource(num_hypotheses=1))
    grid = evaluate(predictor, root, [CATEGORY], (2,), progress=False, source=HypothesisSource(grid=RotationGrid(64)))
    assert (first["hypotheses"], grid["hypotheses"]) == ("generator:1", "grid:64")
    assert grid["per_category"][CATEGORY][2]["sets"] == first["per_category"][CATEGORY][2]["sets"] == 5
    assert grid["head_ms_per_set"] > 0


def test_the_service_crops_are_the_recipes_to_within_resampling_and_evaluate_the_same_way(tmp_path, predictor):
    # `aden evaluate --preprocess service` scores the crops the service makes of the photo files: the same
    # squares (snapped to pixels) resized by torch instead of Pillow, with the same cameras. On a real photo;
    # the tolerance tells them from crops one pixel off.
    from PIL import Image
    from skimage import data

    root = write_fixture(tmp_path)
    photo = Image.fromarray(data.astronaut()).resize((200, 100))
    for path in root.glob(f"{CATEGORY}/*/images/*.jpg"):
        photo.save(path, quality=95)
    recipe = CO3DDataset(root, [CATEGORY], "test", 64, 5, num_orders=5)
    served = CO3DDataset(root, [CATEGORY], "test", 64, 5, num_orders=5, preprocess="service")
    order = recipe.orders[0][0][:3]
    a, b = recipe.get_set(0, order), served.get_set(0, order)
    assert ((a["images"] - b["images"]).abs().mean(dim=(1, 2, 3)) < 0.03).all()
    assert ((a["images"].roll(1, dims=-1) - b["images"]).abs().mean(dim=(1, 2, 3)) > 0.06).all()
    assert torch.allclose(a["crop_params"], b["crop_params"], atol=2 * 2 / 100)  # two pixels of the short side
    assert torch.equal(a["rotations"], b["rotations"])
    results = evaluate(predictor, root, [CATEGORY], (2,), progress=False, preprocess="service")
    assert results["seen"][2]["sets"] == 5
    with pytest.raises(ValueError, match="jitter"):
        CO3DDataset(root, [CATEGORY], "train", 64, 3, preprocess="service")
