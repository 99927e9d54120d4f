"""COLMAP and nerfstudio exports by round trips and by projecting points each tool's way; the plots."""

from __future__ import annotations

import dataclasses
import io
import json
import math

import numpy as np
import pytest
import torch
from PIL import Image

from model.geometry import matrix_to_quaternion, random_rotations
from service.client.cli import load_ground_truth
from service.client.export import (
    Frame,
    Intrinsics,
    export,
    intrinsics_of,
    matrix_to_quaternion_wxyz,
    quaternion_wxyz_to_matrix,
    read_colmap,
    read_nerfstudio,
    write_colmap,
    write_nerfstudio,
)
from service.client.plot import align_ground_truth, plot_estimate, sphere_coordinates
from service.client.results import (
    ImageEstimate,
    ModelRef,
    PoseEstimate,
    PoseServiceError,
    Timing,
    make_hypothesis,
    make_mode,
)

K = Intrinsics(640, 480, 500.0, 510.0, 320.0, 240.0)


def _poses(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rotations = random_rotations(n, torch.Generator().manual_seed(seed), dtype=torch.float64).numpy()
    rng = np.random.default_rng(seed)
    return [(r, rng.normal(size=3)) for r in rotations]


def _estimate(poses, top_k: int = 4, seed: int = 0) -> PoseEstimate:
    rng = np.random.default_rng(seed)
    images = []
    for index, (rotation, translation) in enumerate(poses):
        hypotheses = []
        others = _poses(top_k - 1, seed + 10 + index)
        probabilities = sorted(rng.dirichlet(np.ones(top_k)), reverse=True)
        for (r, t), p in zip([(rotation, translation), *others], probabilities, strict=True):
            q = matrix_to_quaternion(torch.from_numpy(r)).numpy()
            hypotheses.append(make_hypothesis(r, q, t, p))
        images.append(ImageEstimate(index, f"view{index}.png", hypotheses))
    return PoseEstimate("rid", images, ModelRef("aden", "v", "tiny"), "opencv", Timing(0, 0, 0, 0), "rest")


def test_quaternion_conversion_matches_the_projects_geometry():
    rotations = random_rotations(500, torch.Generator().manual_seed(1), dtype=torch.float64)
    ours = matrix_to_quaternion(rotations).numpy()  # xyzw, w >= 0
    for rotation, xyzw in zip(rotations.numpy(), ours, strict=True):
        wxyz = matrix_to_quaternion_wxyz(rotation)
        assert np.allclose(wxyz, [xyzw[3], *xyzw[:3]], atol=1e-9) or np.allclose(wxyz, -np.r_[xyzw[3], xyzw[:3]])
        assert np.allclose(quaternion_wxyz_to_matrix(wxyz), rotation, atol=1e-12)
    half_turn = np.diag([1.0, -1.0, -1.0])  # trace -1: the branch Shepperd's method exists for
    assert np.allclose(quaternion_wxyz_to_matrix(matrix_to_quaternion_wxyz(half_turn)), half_turn)


def _project_opencv(rotation, translation, k: Intrinsics, point):
    x = rotation @ point + translation
    return np.array([k.fx * x[0] / x[2] + k.cx, k.fy * x[1] / x[2] + k.cy])


def test_colmap_round_trip_and_projection(tmp_path):
    poses = _poses(6)
    frames = [Frame(f"f{i}.jpg", r, t, K) for i, (r, t) in enumerate(poses)]
    write_colmap(tmp_path, frames)
    back = read_colmap(tmp_path)
    assert [f.name for f in back] == [f.name for f in frames]
    assert (tmp_path / "points3D.txt").read_text().count("\n") == 3  # header only
    lines = [line for line in (tmp_path / "images.txt").read_text().splitlines() if not line.startswith("#")]
    for frame, again, line in zip(frames, back, lines[0::2], strict=True):
        assert np.allclose(again.rotation, frame.rotation, atol=1e-12)
        assert np.allclose(again.translation, frame.translation, atol=1e-12)
        assert again.intrinsics == K
        # COLMAP's own reading of the line: QW QX QY QZ (Hamilton, world-to-camera) then TX TY TZ.
        w, x, y, z, *t = (float(v) for v in line.split()[1:8])
        colmap_r = np.array(
            [
                [1 - 2 * y * y - 2 * z * z, 2 * x * y - 2 * w * z, 2 * z * x + 2 * w * y],
                [2 * x * y + 2 * w * z, 1 - 2 * x * x - 2 * z * z, 2 * y * z - 2 * w * x],
                [2 * z * x - 2 * w * y, 2 * y * z + 2 * w * x, 1 - 2 * x * x - 2 * y * y],
            ]
        )
        point = frame.rotation.T @ (np.array([0.1, -0.2, 3.0]) - frame.translation)  # 3 m in front of the camera
        assert np.allclose(
            _project_opencv(colmap_r, np.array(t), K, point), [K.fx * 0.1 / 3 + K.cx, K.fy * -0.2 / 3 + K.cy]
        )


def test_nerfstudio_round_trip_and_opengl_projection(tmp_path):
    poses = _poses(5, seed=3)
    frames = [Frame(f"f{i}.jpg", r, t, K) for i, (r, t) in enumerate(poses)]
    path = write_nerfstudio(tmp_path, frames)
    body = json.loads(path.read_text())
    assert body["camera_model"] == "OPENCV"
    assert body["frames"][0]["file_path"] == "images/f0.jpg"
    back = read_nerfstudio(tmp_path)
    rng = np.random.default_rng(0)
    for frame, again, entry in zip(frames, back, body["frames"], strict=True):
        assert np.allclose(again.rotation, frame.rotation, atol=1e-12)
        assert np.allclose(again.translation, frame.translation, atol=1e-12)
        c2w = np.array(entry["transform_matrix"])
        assert np.allclose(c2w[3], [0, 0, 0, 1])
        assert np.allclose(c2w[:3, :3] @ c2w[:3, :3].T, np.eye(3))
        # nerfstudio's camera: looks along -z, y up; pixel v grows downwards.
        for _ in range(5):
            point = frame.rotation.T @ (rng.uniform([-1, -1, 2], [1, 1, 5]) - frame.translation)
            local = np.linalg.inv(c2w) @ np.r_[point, 1.0]
            depth = -local[2]
            assert depth > 0
            gl_pixel = [K.fx * local[0] / depth + K.cx, -K.fy * local[1] / depth + K.cy]
            assert np.allclose(gl_pixel, _project_opencv(frame.rotation, frame.translation, K, point))


def test_export_writes_images_and_unique_names(tmp_path):
    png = io.BytesIO()
    Image.new("RGB", (64, 48)).save(png, format="PNG")
    estimate = _estimate(_poses(3))
    estimate.images[1] = ImageEstimate(1, "view0.png", estimate.images[1].hypotheses)  # a duplicate name
    export(estimate, [png.getvalue()] * 3, "nerfstudio", tmp_path / "ns")
    frames = read_nerfstudio(tmp_path / "ns")
    assert [f.name for f in frames] == ["view0.png", "view0_2.png", "view2.png"]
    assert all((tmp_path / "ns" / "images" / f.name).is_file() for f in frames)
    focal = 64 / (2 * math.tan(math.radians(30)))
    assert frames[0].intrinsics == Intrinsics(64, 48, focal, focal, 32.0, 24.0)
    with pytest.raises(PoseServiceError, match="must be one of colmap, nerfstudio"):
        export(estimate, [png.getvalue()] * 3, "ply", tmp_path / "x")
    with pytest.raises(PoseServiceError, match="cannot read the image"):
        export(estimate, [b"junk"] * 3, "colmap", tmp_path / "y")


def test_intrinsics_follow_exif_orientation_and_focal_length():
    image = Image.new("RGB", (80, 40))
    exif = Image.Exif()
    exif[0x0112] = 6  # rotated 90 degrees: displayed 40 x 80
    exif.get_ifd(0x8769)[0xA405] = 24  # 24 mm equivalent
    buffer = io.BytesIO()
    image.save(buffer, format="JPEG", exif=exif)
    k = intrinsics_of(buffer.getvalue())
    assert (k.width, k.height) == (40, 80)
    assert k.fx == pytest.approx(24 * 80 / 36)


def test_sphere_coordinates_of_known_rotations():
    lon, lat, roll = sphere_coordinates(np.eye(3))
    assert (lon, lat, roll) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    # A camera turned 90 degrees to its right (about its y axis, down) looks at longitude +90.
    turn = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])  # world-to-camera: R[2] = view dir
    lon, lat, _ = sphere_coordinates(turn)
    assert (math.degrees(lon), math.degrees(lat)) == pytest.approx((90.0, 0.0), abs=1e-9)
    tilted_up = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # looks along -y: up
    assert math.degrees(sphere_coordinates(tilted_up)[1]) == pytest.approx(90.0)


def _relative_poses(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses in the service's frame: camera 0 has R = I, t = [0, 0, 1]; the others look roughly at the origin."""
    poses = [(np.eye(3), np.array([0.0, 0.0, 1.0]))]
    for rotation, _ in _poses(n - 1, seed):
        centre = -rotation[2] * (1.0 + 0.2 * seed)  # behind the camera along its view direction
        poses.append((rotation, -rotation @ centre))
    return poses


def test_ground_truth_is_aligned_to_the_first_camera():
    poses = _relative_poses(5, seed=5)
    # The same cameras in another world frame: X' = s Q X + d, so R' = R Q^T, t' = s t - R Q^T d.
    q = random_rotations(1, torch.Generator().manual_seed(9), dtype=torch.float64).numpy()[0]
    s, d = 3.7, np.array([0.4, -2.0, 5.0])
    elsewhere = [(r @ q.T, s * t - r @ q.T @ d) for r, t in poses]
    for (ra, ta), (r, t) in zip(align_ground_truth(elsewhere, poses), poses, strict=True):
        assert np.allclose(ra, r, atol=1e-12)
        assert np.allclose(ta, t, atol=1e-12)


def test_plot_writes_a_png_with_ground_truth(tmp_path):
    poses = _relative_poses(4, seed=2)
    estimate = _estimate(poses, top_k=20)
    gt_file = tmp_path / "truth.json"
    gt_file.write_text(json.dumps([{"rotation": r.tolist(), "translation": t.tolist()} for r, t in poses]))
    truth = load_ground_truth(gt_file)
    out = plot_estimate(estimate, tmp_path / "plot.png", truth, [K] * 4)
    with Image.open(out) as image:
        assert image.format == "PNG"
        assert image.size[0] > 1000
        pixels = np.asarray(image.convert("L"))
    assert pixels.std() > 10  # something was drawn
    with pytest.raises(PoseServiceError, match="ground truth has 3 poses"):
        plot_estimate(estimate, tmp_path / "bad.png", truth[:3])
    write_colmap(tmp_path / "colmap", [Frame(f"{i}.png", r, t, K) for i, (r, t) in enumerate(poses)])
    assert all(np.allclose(a[0], b[0]) for a, b in zip(load_ground_truth(tmp_path / "colmap"), poses, strict=True))


def test_plot_draws_each_photos_modes(tmp_path):
    poses = _relative_poses(3, seed=5)
    plain = _estimate(poses, top_k=12)
    images = []
    for image in plain.images:
        modes = [make_mode(h.rotation, h.quaternion_xyzw, h.translation, 0.3, 4.0, 7) for h in image.hypotheses[:2]]
        images.append(dataclasses.replace(image, modes=modes))  # titles unchanged: only the modes differ
    with_modes = dataclasses.replace(plain, images=images)
    drawn = []
    for name, estimate in (("plain.png", plain), ("modes.png", with_modes)):
        with Image.open(plot_estimate(estimate, tmp_path / name)) as image:
            drawn.append(np.asarray(image.convert("L"), dtype=np.int16))
    assert drawn[0].shape == drawn[1].shape
    assert (np.abs(drawn[0] - drawn[1]) > 60).sum() > 500  # squares, numbers and legends were added
