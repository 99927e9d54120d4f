"""One batch may hold sets of different N: padding must not change any real image's outputs."""

import pytest
import torch

from model.aden import ADen
from model.config import cpu, paper, tiny

PREDICTIONS = ("pred_quaternions", "pred_translations", "pred_logits", "features")


def random_set(views: int, size: int, seed: int):
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(views, 3, size, size, generator=gen), torch.randn(views, 3, generator=gen)


def pad(sets, n_max):
    images = torch.zeros(len(sets), n_max, *sets[0][0].shape[1:])
    crops = torch.zeros(len(sets), n_max, 3)
    mask = torch.zeros(len(sets), n_max, dtype=torch.bool)
    for b, (im, cp) in enumerate(sets):
        images[b, : len(im)], crops[b, : len(im)], mask[b, : len(im)] = im, cp, True
    # Garbage in the padded slots: a leak would show.
    images[~mask] = 1e3
    crops[~mask] = -7.0
    return images, crops, mask


@pytest.mark.parametrize("mode", ["eval", "train"])
@pytest.mark.parametrize("preset", [tiny, cpu], ids=["tiny", "cpu"])
def test_mixed_batch_of_2_and_10_images_matches_each_set_alone(preset, mode):
    config = preset().model.replace(pretrained_backbone=False)
    model = ADen(config)
    model.train(mode == "train")
    small, large = random_set(2, config.image_size, 1), random_set(10, config.image_size, 2)
    with torch.no_grad():
        batched = model(*pad([small, large], 10))
        alone = [model(im[None], cp[None]) for im, cp in (small, large)]
    for b, (set_outputs, views) in enumerate(zip(alone, (2, 10), strict=True)):
        for key in PREDICTIONS:
            assert torch.allclose(batched[key][b, :views], set_outputs[key][0], atol=2e-5, rtol=1e-4), key


def test_paper_backbone_keeps_images_independent_in_training_mode():
    # GroupNorm (not BatchNorm): an image's feature is the same whatever else is in its batch.
    model = ADen(paper().model.replace(depth=1))
    model.train()
    images = torch.randn(3, 3, 64, 64)
    with torch.no_grad():
        together = model.backbone(images)
        apart = torch.cat([model.backbone(images[i : i + 1]) for i in range(3)])
    assert torch.allclose(together, apart, atol=1e-4)


def test_reference_encoding_marks_image_one_only():
    model = ADen(tiny().model).eval()
    im, cp = random_set(3, 32, 5)
    with torch.no_grad():
        base = model.encode(im[None], cp[None], torch.ones(1, 3, dtype=torch.bool))
        model.fusion.reference_encoding.zero_()
        without = model.encode(im[None], cp[None], torch.ones(1, 3, dtype=torch.bool))
    # Swapping the reference encoding changes image 1's features (and through attention, the others).
    assert not torch.allclose(base[0, 0], without[0, 0], atol=1e-4)
