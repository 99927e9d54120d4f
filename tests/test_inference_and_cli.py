"""The predictor on real photos, and the `aden` command line as a user runs it."""

import json
import subprocess
import sys

import pytest
import torch
from PIL import Image
from skimage import data as skdata

from model.inference import PosePredictor


@pytest.fixture(scope="module")
def photos():
    left, right, _ = skdata.stereo_motorcycle()
    return [Image.fromarray(left), Image.fromarray(right), Image.fromarray(skdata.coffee())]


def test_predictor_answers_every_photo_with_ranked_hypotheses(photos):
    predictor = PosePredictor.from_preset("tiny")
    poses = predictor.predict(photos, boxes=[None, (100, 50, 500, 400), None], top_k=4)
    assert len(poses) == 3
    assert torch.equal(poses[0].rotations[0], torch.eye(3))
    for image in poses[1:]:
        assert image.rotations.shape == (4, 3, 3)
        assert image.translations.shape == (4, 3)
        assert (image.probabilities[:-1] >= image.probabilities[1:]).all()


def test_batched_sets_equal_sets_predicted_alone(photos):
    predictor = PosePredictor.from_preset("tiny")
    small = [predictor.prepare(p) for p in photos[:2]]
    large = [predictor.prepare(p) for p in photos * 3]
    as_set = [(torch.stack([c for c, _ in s]), torch.stack([p for _, p in s])) for s in (small, large)]
    together = predictor.predict_prepared(as_set, top_k=2)
    for b, one in enumerate(as_set):
        alone = predictor.predict_prepared([one], top_k=2)[0]
        for a, t in zip(alone, together[b], strict=True):
            assert torch.allclose(a.rotations, t.rotations, atol=1e-5)
            assert torch.allclose(a.probabilities, t.probabilities, atol=1e-5)


def test_uint8_crops_give_the_same_poses_as_normalised_ones(photos):
    # The service hands the predictor uint8 pixels and the predictor normalises them (model/preprocess.py).
    from model.preprocess import centre_square_box, crop_and_resize_pixels, normalize, pixels_chw

    predictor = PosePredictor.from_preset("tiny")
    size = predictor.config.image_size
    pixels = [crop_and_resize_pixels(p, centre_square_box(*p.size), size) for p in photos[:3]]
    params = torch.tensor([[0.0, 0.0, 2.0]] * 3)
    as_uint8 = predictor.predict_prepared([(torch.stack([pixels_chw(p) for p in pixels]), params)], top_k=3)[0]
    as_float = predictor.predict_prepared([(torch.stack([normalize(p) for p in pixels]), params)], top_k=3)[0]
    for a, b in zip(as_uint8, as_float, strict=True):
        assert torch.equal(a.rotations, b.rotations)
        assert torch.equal(a.probabilities, b.probabilities)


def test_every_photo_has_modes_and_the_temperature_tempers_them(photos):
    predictor = PosePredictor.from_preset("tiny")
    raw = predictor.predict(photos, top_k=6)
    predictor.temperature = 3.0
    tempered = predictor.predict(photos, top_k=6)
    reference = raw[0]
    assert reference.modes.probabilities.tolist() == [1.0]
    assert torch.equal(reference.modes.rotations[0], torch.eye(3))
    assert reference.mass_within_15deg == 1.0
    assert not reference.symmetric
    for a, t in zip(raw[1:], tempered[1:], strict=True):
        assert torch.equal(a.rotations, t.rotations)  # the same ranking
        # p_T is proportional to p^(1 / T): log-ratios to the top shrink by T.
        assert torch.allclose(
            (t.probabilities / t.probabilities[0]).log(), (a.probabilities / a.probabilities[0]).log() / 3.0, atol=1e-4
        )
        for image in (a, t):
            assert 1 <= len(image.modes) <= 8
            assert float(image.modes.probabilities.sum()) <= 1 + 1e-6
            assert (image.modes.probabilities[:-1] >= image.modes.probabilities[1:]).all()
            # The top-1 represents one mode; that mode holds exactly the mass within 15 degrees of it.
            own = [k for k in range(len(image.modes)) if torch.equal(image.modes.rotations[k], image.best_rotation)]
            if own:
                assert float(image.modes.probabilities[own[0]]) == pytest.approx(image.mass_within_15deg, abs=1e-6)
        assert float(t.probabilities[0]) < float(a.probabilities[0])  # flatter: the top holds less


def test_predictor_refuses_wrong_counts_with_actionable_messages(photos):
    predictor = PosePredictor.from_preset("tiny")
    with pytest.raises(ValueError, match="2-10 images"):
        predictor.predict(photos[:1])
    with pytest.raises(ValueError, match="one box"):
        predictor.predict(photos[:2], boxes=[None])


def aden(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "model.cli", *args], capture_output=True, text=True, timeout=timeout, check=False
    )


def test_cli_help_lists_the_subcommands():
    result = aden("--help")
    assert result.returncode == 0
    assert "demo" in result.stdout
    assert "info" in result.stdout
    assert "calibrate" in result.stdout


def test_cli_info_reports_parameter_counts():
    result = aden("info", "--preset", "tiny")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["config"]["name"] == "tiny"
    assert report["parameters"]["total"] == sum(
        report["parameters"][k] for k in ("backbone", "fusion", "generator", "discriminator")
    )


def test_cli_demo_prints_a_table_for_real_photos(tmp_path, photos):
    paths = []
    for i, photo in enumerate(photos):
        paths.append(tmp_path / f"{i}.jpg")
        photo.save(paths[-1])
    result = aden("demo", *map(str, paths), "--preset", "tiny", "--top-k", "2")
    assert result.returncode == 0, result.stderr
    rows = [line for line in result.stdout.splitlines() if line.strip()[:1].isdigit()]
    assert len(rows) == 1 + 2 * 2  # the reference image once, then top-2 for each other image
    assert "UNTRAINED" in result.stdout


def test_cli_demo_refuses_a_single_photo(tmp_path, photos):
    path = tmp_path / "one.jpg"
    photos[0].save(path)
    result = aden("demo", str(path), "--preset", "tiny")
    assert result.returncode != 0
    assert "2-10 photos" in result.stderr
