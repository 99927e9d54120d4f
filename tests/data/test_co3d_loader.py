"""The CO3D v2 loader on a hand-written fixture: filters, boxes, crops, crop parameters, cameras, orders."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from model.data.co3d import CO3DDataset, build_index, mask_to_bbox
from model.data.co3d_format import opencv_camera, pixel_intrinsics_from_ndc
from model.geometry import camera_centers
from model.preprocess import IMAGENET_MEAN, IMAGENET_STD
from tests.data.co3d_fixture import CATEGORY, good_cameras, write_fixture


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return write_fixture(tmp_path_factory.mktemp("co3d"))


def test_filters_keep_only_good_sequences_and_frames(root):
    train = build_index(root, CATEGORY, "train", min_frames=2)
    assert [s.name for s in train] == ["seq_good"]
    assert [f.frame_number for f in train[0].frames] == [1, 11, 21, 41]  # frame index 3 (number 31): empty mask
    test = build_index(root, CATEGORY, "test", min_frames=2)
    assert [s.name for s in test] == ["seq_test"]
    # Sequences shorter than a set are dropped: seq_good has 4 usable frames.
    assert build_index(root, CATEGORY, "train", min_frames=5) == []


def test_boxes_match_hand_worked_values(root):
    frames = build_index(root, CATEGORY, "train")[0].frames
    assert frames[0].bbox == (50, 20, 90, 60)  # cols 50..89, rows 20..59, +1 on the max corner
    assert frames[1].bbox == (95, 30, 140, 61)  # soft pixel 110/255 at (60, 95) counts, 100/255 at (5, 5) not
    assert frames[3].bbox == (0, 0, 200, 100)
    assert mask_to_bbox(np.zeros((4, 4))) is None


def test_eval_crop_and_crop_parameters_match_hand_worked_values(root):
    ds = CO3DDataset(root, [CATEGORY], split="train", image_size=46, num_images=2, jitter=False, fixed_orders=False)
    item = ds.get_set(0, [0, 1])
    # Frame 0: box side 40 -> 46, centre (70, 40): square [47, 17, 93, 63];
    # cc = 2 * (70, 40) / 100 - 1 = (0.4, -0.2) -> [-0.4, 0.2, 2 * 46 / 100].
    assert torch.allclose(item["crop_boxes"][0], torch.tensor([47.0, 17.0, 93.0, 63.0]))
    assert torch.allclose(item["crop_params"][0], torch.tensor([-0.4, 0.2, 0.92]), atol=1e-6)
    # Frame 1: box (95, 30, 140, 61): side 45 * 1.15 = 51.75, centre (117.5, 45.5).
    assert torch.allclose(item["crop_boxes"][1], torch.tensor([91.625, 19.625, 143.375, 71.375]))
    assert torch.allclose(item["crop_params"][1], torch.tensor([-1.35, 0.09, 1.035]), atol=1e-6)
    # At 46 px the crop of frame 0 is 1:1 with the photo: photo column 70 (red | blue) is crop column 23.
    mean, std = torch.tensor(IMAGENET_MEAN).view(3, 1, 1), torch.tensor(IMAGENET_STD).view(3, 1, 1)
    rgb = item["images"][0] * std + mean
    assert item["images"].shape == (2, 3, 46, 46)
    assert torch.allclose(rgb[:, :, :22].mean((1, 2)), torch.tensor([1.0, 0.0, 0.0]), atol=0.03)
    assert torch.allclose(rgb[:, :, 24:].mean((1, 2)), torch.tensor([0.0, 0.0, 1.0]), atol=0.03)


def test_training_jitter_stays_in_relposepp_ranges(root):
    ds = CO3DDataset(root, [CATEGORY], split="train", image_size=32, num_images=2, jitter=True, fixed_orders=False)
    rng = np.random.default_rng(3)
    sides, shifts = [], []
    for _ in range(40):
        box = ds.get_set(0, [0, 1], rng=rng)["crop_boxes"][0]
        sides.append(float(box[2] - box[0]) / 40)
        shifts += [(float(box[0] + box[2]) / 2 - 70) / 40, (float(box[1] + box[3]) / 2 - 40) / 40]
    assert min(sides) >= 1.1
    assert max(sides) <= 1.2
    assert max(sides) - min(sides) > 0.05
    assert max(abs(s) for s in shifts) <= 0.07 + 1e-6
    assert max(abs(s) for s in shifts) > 0.03


def test_sloppy_jitter_crops_the_evaluation_square_of_a_box_up_to_20_percent_off(root):
    ds = CO3DDataset(
        root, [CATEGORY], split="train", image_size=32, num_images=2, fixed_orders=False, crop_jitter="sloppy"
    )
    rng = np.random.default_rng(3)
    side_ratios, centre_shifts = [], []
    for _ in range(40):
        item = ds.get_set(0, [0, 1], rng=rng)
        used, mask, square = item["object_boxes"][0], item["mask_boxes"][0], item["crop_boxes"][0]
        w, h = float(used[2] - used[0]), float(used[3] - used[1])
        assert float(square[2] - square[0]) == pytest.approx(1.15 * max(w, h), rel=1e-5)  # the evaluation scale
        mask_w = float(mask[2] - mask[0])
        side_ratios.append(w / mask_w)
        centre_shifts.append(abs(float(used[0] + used[2]) / 2 - float(mask[0] + mask[2]) / 2) / mask_w)
    assert min(side_ratios) >= 1 / 1.2 - 1e-6
    assert max(side_ratios) <= 1.2 + 1e-6
    assert max(side_ratios) - min(side_ratios) > 0.15  # wider than RelPose++'s 1.1-1.2
    assert max(centre_shifts) <= 0.1 + 1e-6
    assert max(centre_shifts) > 0.05
    with pytest.raises(ValueError, match="crop_jitter"):
        CO3DDataset(root, [CATEGORY], split="train", crop_jitter="wild")


def test_cameras_convert_to_opencv_and_normalise_to_first(root):
    entry = build_index(root, CATEGORY, "train")[0]
    cams = good_cameras()
    kept = [0, 1, 2, 4]
    for frame, k in zip(entry.frames, kept, strict=True):
        r, t, K = opencv_camera(frame.viewpoint, (100, 200))
        assert torch.allclose(r, torch.tensor(cams[k][0]), atol=1e-12)
        assert torch.allclose(t, torch.tensor(cams[k][1]), atol=1e-12)
        # ndc_isotropic: s = 50 px, f = 2 * 50, c = (100, 50) - (0.1, -0.2) * 50.
        assert torch.allclose(K, torch.tensor([[100.0, 0, 95], [0, 100, 60], [0, 0, 1]], dtype=K.dtype))
    ds = CO3DDataset(root, [CATEGORY], split="train", image_size=32, num_images=3, jitter=False, fixed_orders=False)
    item = ds.get_set(0, [2, 0, 3])
    r, t = item["rotations"].double(), item["translations"].double()
    assert torch.allclose(r[0], torch.eye(3, dtype=r.dtype), atol=1e-6)
    assert torch.allclose(t[0], torch.tensor([0.0, 0.0, 1.0], dtype=t.dtype), atol=1e-6)  # axes meet at POINT
    raw = [torch.tensor(cams[k][0]) for k in (2, 0, 4)]
    for i in range(3):
        assert torch.allclose(r[i], raw[i] @ raw[0].T, atol=1e-6)
    # Every camera looked at POINT from RADIUS: after normalisation all sit at distance 1 from the origin.
    assert torch.allclose(camera_centers(r, t).norm(dim=-1), torch.ones(3, dtype=r.dtype), atol=1e-6)
    assert torch.equal(item["frame_numbers"], torch.tensor([21, 1, 41]))


def test_opencv_projection_agrees_with_pytorch3d_ndc_projection(root):
    """The same world point through CO3D's PyTorch3D NDC maths (written out) and through our OpenCV K [R | t]."""
    entry = build_index(root, CATEGORY, "train")[0]
    x = np.array([1.3, 1.8, 3.2])
    for frame in entry.frames:
        vp = frame.viewpoint
        xc = x @ np.array(vp["R"]) + np.array(vp["T"])  # PyTorch3D camera: x left, y up
        ndc = np.array(vp["focal_length"]) * xc[:2] / xc[2] + np.array(vp["principal_point"])
        px_p3d = np.array([200.0, 100.0]) / 2 - ndc * min(200, 100) / 2  # PyTorch3D's NDC -> pixels
        r, t, K = opencv_camera(vp, (100, 200))
        uvw = K @ (r @ torch.tensor(x) + t)
        assert np.allclose((uvw[:2] / uvw[2]).numpy(), px_p3d, atol=1e-9)
    k_bounds = pixel_intrinsics_from_ndc([2.0, 2.0], [0.0, 0.0], (100, 200), "ndc_norm_image_bounds")
    assert torch.allclose(k_bounds.diagonal()[:2], torch.tensor([200.0, 100.0], dtype=k_bounds.dtype))
    with pytest.raises(ValueError, match="intrinsics_format"):
        pixel_intrinsics_from_ndc([2.0, 2.0], [0.0, 0.0], (100, 200), "screen")


def test_fixed_test_orders_are_stable_permutations(root):
    a = CO3DDataset(root, [CATEGORY], split="test", image_size=32, num_images=3)
    b = CO3DDataset(root, [CATEGORY], split="test", image_size=32, num_images=3)
    assert len(a) == 5
    assert a.orders == b.orders
    orders = a.orders[0]
    assert all(sorted(o) == list(range(6)) for o in orders)
    assert len({tuple(o) for o in orders}) == 5
    for k in range(5):
        item = a[k]
        assert item["order"] == k
        assert item["frame_indices"].tolist() == orders[k][:3]
    assert CO3DDataset(root, [CATEGORY], split="test", image_size=32, num_images=3, seed=1).orders != a.orders


def test_training_items_sample_random_set_sizes(root):
    ds = CO3DDataset(root, [CATEGORY], split="train", image_size=32, num_images=(2, 4))
    torch.manual_seed(0)
    sizes = {len(ds[0]["images"]) for _ in range(20)}
    assert sizes == {2, 3, 4}


def test_bad_arguments_get_clear_errors(root, tmp_path):
    with pytest.raises(ValueError, match="one set size"):
        CO3DDataset(root, [CATEGORY], split="test", num_images=(2, 4))
    with pytest.raises(ValueError, match="split"):
        build_index(root, CATEGORY, "dev")
    with pytest.raises(FileNotFoundError, match="not a CO3D v2 category"):
        build_index(tmp_path, "nothing", "train")
    with pytest.raises(ValueError, match="no CO3D categories"):
        CO3DDataset(tmp_path)


def test_bbox_cache_is_written_and_reused(root, tmp_path):
    cache = tmp_path / "boxes.json"
    first = build_index(root, CATEGORY, "train", bbox_cache=cache)
    assert cache.is_file()
    assert build_index(root, CATEGORY, "train", bbox_cache=cache) == first


def test_keep_first_sequences_keeps_each_categorys_first_ones_and_their_orders(root):
    ds = CO3DDataset(root, [CATEGORY], split="test", image_size=32, num_images=2)
    entry, orders = ds.sequences[0], ds.orders[0]
    names = [("a", "cat_a"), ("b", "cat_b"), ("c", "cat_a"), ("d", "cat_a"), ("e", "cat_b")]
    ds.sequences = [dataclasses.replace(entry, name=n, category=c) for n, c in names]
    ds.orders = [[[k]] for k in range(len(names))]  # tells the kept orders apart
    ds.keep_first_sequences(2)
    assert [s.name for s in ds.sequences] == ["a", "b", "c", "e"]
    assert ds.orders == [[[0]], [[1]], [[2]], [[4]]]
    assert orders  # the fixture's test split has fixed orders, which the filter must keep aligned
