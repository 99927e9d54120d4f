"""collate_sets: sets of different N become one padded batch with a mask."""

from __future__ import annotations

import pytest
import torch

from model.data.collate import collate_sets


def _set(n: int, fill: float) -> dict:
    return {
        "images": torch.full((n, 3, 8, 8), fill),
        "crop_params": torch.full((n, 3), fill),
        "rotations": torch.full((n, 3, 3), fill),
        "translations": torch.full((n, 3), fill),
        "frame_numbers": torch.arange(n) + 100,
        "category": f"cat{n}",
        "order": -1,
    }


def test_pads_to_largest_set_with_mask_zeros_and_identity():
    batch = collate_sets([_set(2, 1.0), _set(5, 2.0), _set(3, 3.0)])
    assert batch["images"].shape == (3, 5, 3, 8, 8)
    assert batch["rotations"].shape == (3, 5, 3, 3)
    assert batch["translations"].shape == (3, 5, 3)
    assert batch["mask"].dtype == torch.bool
    assert batch["mask"].tolist() == [[True] * 2 + [False] * 3, [True] * 5, [True] * 3 + [False] * 2]
    # Real entries are copied through, in order.
    assert torch.all(batch["images"][1] == 2.0)
    assert torch.all(batch["crop_params"][0, :2] == 1.0)
    # Padding: zero images and translations, identity rotations, -1 frame numbers.
    assert torch.all(batch["images"][0, 2:] == 0)
    assert torch.all(batch["translations"][2, 3:] == 0)
    assert torch.equal(batch["rotations"][0, 2:], torch.eye(3).expand(3, 3, 3))
    assert batch["frame_numbers"][0].tolist() == [100, 101, -1, -1, -1]
    assert batch["category"] == ["cat2", "cat5", "cat3"]
    assert batch["order"] == [-1, -1, -1]


def test_equal_sizes_need_no_padding_and_empty_batch_is_an_error():
    batch = collate_sets([_set(4, 1.0), _set(4, 2.0)])
    assert batch["mask"].all()
    assert batch["images"].shape[1] == 4
    with pytest.raises(ValueError, match="at least one"):
        collate_sets([])
