"""The calibration error on known inputs, and the temperature fit on logits drawn at a known temperature."""

import math

import pytest
import torch

from model.calibration import expected_calibration_error, fit_temperature, region_nll, reliability_bins


def test_ece_of_known_inputs():
    confident = torch.full((10,), 0.9)
    nine_right = torch.tensor([True] * 9 + [False])
    assert expected_calibration_error(confident, nine_right) == pytest.approx(0.0, abs=1e-6)  # 0.9 in float32
    half_right = torch.tensor([True] * 5 + [False] * 5)
    assert expected_calibration_error(confident, half_right) == pytest.approx(0.4)
    # Two bins of four: 0.25 with one right (|0.25 - 0.25| = 0), 0.75 with all right (|1 - 0.75| = 0.25).
    confidences = torch.tensor([0.25] * 4 + [0.75] * 4)
    correct = torch.tensor([True, False, False, False] + [True] * 4)
    assert expected_calibration_error(confidences, correct) == pytest.approx(0.125)
    # Different confidences in one bin are averaged before the gap is taken (bin [0.6, 0.667) of 15).
    assert expected_calibration_error(torch.tensor([0.61, 0.65]), torch.tensor([True, False])) == pytest.approx(0.13)


def test_reliability_bins_hold_every_sample_once_and_one_falls_in_the_last():
    confidences = torch.tensor([0.0, 0.05, 0.5, 0.99, 1.0])
    rows = reliability_bins(confidences, torch.tensor([False, True, True, True, True]), bins=15)
    assert sum(r["count"] for r in rows) == 5
    assert rows[0]["count"] == 2
    assert rows[0]["accuracy"] == 0.5
    assert rows[-1]["count"] == 2
    assert rows[-1]["confidence"] == pytest.approx(0.995)
    assert rows[7]["count"] == 1  # 0.5 * 15 = 7.5
    assert rows[3]["confidence"] is None
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        reliability_bins(torch.tensor([1.2]), torch.tensor([True]))


def test_region_nll_is_the_log_of_the_mass_inside():
    logits = torch.tensor([[2.0, 0.0, -1.0]])
    inside = torch.tensor([[False, True, True]])
    p = torch.softmax(logits.double() / 2.0, -1)[0]
    assert region_nll(logits, inside, 2.0) == pytest.approx(-math.log(float(p[1] + p[2])), rel=1e-9)


@pytest.mark.parametrize("true_temperature", [0.5, 2.5, 8.0])
def test_the_fit_recovers_the_temperature_the_outcomes_were_drawn_at(true_temperature):
    gen = torch.Generator().manual_seed(int(true_temperature * 10))
    logits = torch.randn(8000, 40, generator=gen) * 5
    drawn = torch.multinomial(torch.softmax(logits / true_temperature, -1), 1, generator=gen)[:, 0]
    inside = torch.nn.functional.one_hot(drawn, 40).bool()
    fitted, used = fit_temperature(logits, inside)
    assert used == 8000
    assert fitted == pytest.approx(true_temperature, rel=0.05)
    assert region_nll(logits, inside, fitted) <= region_nll(logits, inside, 1.0)


def test_images_without_a_hypothesis_near_the_truth_are_left_out_of_the_fit():
    gen = torch.Generator().manual_seed(3)
    logits = torch.randn(3000, 20, generator=gen)
    drawn = torch.multinomial(torch.softmax(logits / 3.0, -1), 1, generator=gen)[:, 0]
    inside = torch.nn.functional.one_hot(drawn, 20).bool()
    inside[:500] = False
    fitted, used = fit_temperature(logits, inside)
    assert used == 2500
    assert fitted == pytest.approx(3.0, rel=0.15)
    with pytest.raises(ValueError, match="nothing to fit"):
        fit_temperature(logits, torch.zeros_like(inside))
