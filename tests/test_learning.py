"""ADen learns: a few hundred steps on the toy task drive both heads' errors down (asserted, not printed)."""

import pytest
import torch

from model.aden import ADen
from model.config import LossConfig, tiny
from model.criterion import ADenCriterion
from model.geometry import geodesic_distance
from tests.toy_task import make_sets

STEPS = 300


def image2_errors(model, sets):
    """Mean degrees on image 2: best of the M hypotheses (generator), top-ranked one (discriminator)."""
    model.eval()
    with torch.no_grad():
        out = model(sets["images"], sets["crop_params"], sets["mask"])
    model.train()
    errors = geodesic_distance(out["pred_rotations"][:, 1], sets["rotations"][:, 1, None]).rad2deg()
    top1 = errors.gather(-1, out["pred_logits"][:, 1].argmax(-1, keepdim=True))
    return errors.min(-1).values.mean().item(), top1.mean().item()


@pytest.mark.slow  # the default suite's 6-minute budget; `make test-slow` runs it
def test_generator_and_discriminator_errors_fall_on_the_toy_task():
    torch.manual_seed(0)
    model = ADen(tiny().model)
    criterion = ADenCriterion(LossConfig())
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    held_out = make_sets(128, 2, torch.Generator().manual_seed(123), fixed_reference=True)
    best_before, top1_before = image2_errors(model, held_out)
    data = torch.Generator().manual_seed(7)
    for _ in range(STEPS):
        batch = make_sets(16, 2, data, fixed_reference=True)
        losses = criterion(model, model(batch["images"], batch["crop_params"], batch["mask"]), batch)
        optimizer.zero_grad()
        losses["loss"].backward()
        optimizer.step()
    best_after, top1_after = image2_errors(model, held_out)
    # At init the M hypotheses are spread like a grid (best ~37 deg) and the ranking is random (~125 deg).
    assert best_after < 0.75 * best_before, (best_before, best_after)
    assert top1_after < 0.8 * top1_before, (top1_before, top1_after)
    # Far better than a random pick from the same hypotheses: the discriminator has learnt to rank.
    assert top1_after < 100.0
