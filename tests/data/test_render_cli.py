"""`aden render`: headless, deterministic from its seed, CO3D v2 layout, dataset card, unseen kept out of train."""

from __future__ import annotations

import json

import pytest

from model.cli import main
from model.data.co3d_format import read_jgz

TINY = ["--look", "v1", "--frames", "3", "--size", "48", "--sequences-per-object", "2", "--msaa", "0", "--no-progress"]


def _render(out, *extra):
    return main(["render", str(out), "--objects", "duck", "red_ramekin", *TINY, *extra])


def test_layout_card_and_splits(tmp_path):
    out = tmp_path / "a"
    assert _render(out, "--workers", "1", "--test-fraction", "0.5") == 0
    for category in ("toy", "ramekin"):
        assert (out / category / "frame_annotations.jgz").is_file()
        assert (out / category / "sequence_annotations.jgz").is_file()
    toy = json.loads((out / "toy" / "set_lists" / "set_lists_fewview_dev.json").read_text())
    ramekin = json.loads((out / "ramekin" / "set_lists" / "set_lists_fewview_dev.json").read_text())
    assert len(toy["train"]) == 3
    assert len(toy["test"]) == 3
    assert ramekin["train"] == []
    assert len(ramekin["test"]) == 6
    frames = read_jgz(out / "toy" / "frame_annotations.jgz")
    first = frames[0]
    assert first["viewpoint"]["intrinsics_format"] == "ndc_isotropic"
    assert sorted(first["image"]["size"]) == [36, 48]
    assert (out / first["image"]["path"]).is_file()
    assert (out / first["mask"]["path"]).is_file()
    card = json.loads((out / "dataset_card.json").read_text())
    assert card["seed"] == 0
    assert card["num_sequences"] == 4
    assert card["num_frames"] == 12
    assert card["categories"]["unseen (test split only)"] == ["ramekin"]
    assert card["sequences"]["train"] == {"toy": 1}
    assert (out / "dataset_card.md").read_text().startswith("# aden-render")


def test_same_seed_same_bytes_other_seed_other_cameras(tmp_path):
    _render(tmp_path / "a", "--workers", "2")
    _render(tmp_path / "b", "--workers", "1")
    _render(tmp_path / "c", "--workers", "1", "--seed", "1")
    for name in (
        "toy/frame_annotations.jgz",
        "toy/duck_0001/masks/frame000002.png",
        "toy/duck_0001/images/frame000003.jpg",
    ):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    a = read_jgz(tmp_path / "a" / "toy" / "frame_annotations.jgz")
    c = read_jgz(tmp_path / "c" / "toy" / "frame_annotations.jgz")
    assert a[0]["viewpoint"]["R"] != c[0]["viewpoint"]["R"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--frames", "1"], "--frames must be >= 2"),
        (["--size", "8"], "--size"),
        (["--categories", "spaceship"], "unknown categories"),
        (["--objects", "spaceship"], "unknown objects"),
    ],
)
def test_bad_arguments_are_refused_clearly(tmp_path, extra, message):
    with pytest.raises(SystemExit, match=message):
        main(["render", str(tmp_path / "x"), "--no-progress", *extra])


def test_refuses_a_non_empty_output_folder(tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    with pytest.raises(SystemExit, match="not empty"):
        main(["render", str(tmp_path), "--no-progress"])
