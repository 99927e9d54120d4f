"""Rotation maths and the camera convention, as properties over many random inputs."""

import math

import numpy as np
import torch
from hypothesis import given
from hypothesis import strategies as st

from model import geometry as g

seeds = st.integers(min_value=0, max_value=2**31 - 1)


def rotations(seed: int, n: int = 8) -> torch.Tensor:
    return g.random_rotations(n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)


@given(seeds)
def test_quaternion_matrix_round_trip(seed):
    r = rotations(seed)
    q = g.matrix_to_quaternion(r)
    assert torch.allclose(q.norm(dim=-1), torch.ones(len(q), dtype=q.dtype), atol=1e-12)
    assert (q[:, 3] >= 0).all()
    assert torch.allclose(g.quaternion_to_matrix(q), r, atol=1e-10)
    # q and -q are the same rotation; any positive scale is normalised away.
    assert torch.allclose(g.quaternion_to_matrix(-3.5 * q), r, atol=1e-10)


def test_quaternion_order_is_xyzw():
    half = math.sqrt(0.5)
    q = torch.tensor([0.0, 0.0, half, half])  # 90 degrees about z, scalar last
    expected = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert torch.allclose(g.quaternion_to_matrix(q), expected, atol=1e-6)


def test_zero_quaternion_maps_to_identity_not_nan():
    assert torch.equal(g.quaternion_to_matrix(torch.zeros(4)), torch.eye(3))


@given(seeds)
def test_geodesic_distance_symmetric_bounded_and_zero_on_diagonal(seed):
    a, b = rotations(seed), rotations(seed + 1)
    d_ab, d_ba = g.geodesic_distance(a, b), g.geodesic_distance(b, a)
    assert torch.allclose(d_ab, d_ba, atol=1e-9)
    assert (d_ab >= 0).all()
    assert (d_ab <= math.pi + 1e-9).all()
    assert torch.allclose(g.geodesic_distance(a, a), torch.zeros(len(a), dtype=a.dtype), atol=1e-6)


@given(seeds, st.floats(min_value=1e-4, max_value=math.pi - 1e-3))
def test_geodesic_distance_equals_rotation_angle(seed, angle):
    gen = torch.Generator().manual_seed(seed)
    axis = torch.nn.functional.normalize(torch.randn(3, generator=gen, dtype=torch.float64), dim=0)
    q = torch.cat([axis * math.sin(angle / 2), torch.tensor([math.cos(angle / 2)], dtype=torch.float64)])
    base = rotations(seed, 1)[0]
    assert abs(g.geodesic_distance(base, g.quaternion_to_matrix(q) @ base).item() - angle) < 1e-7


@given(seeds)
def test_pairwise_quaternion_distance_matches_matrix_distance(seed):
    a, b = rotations(seed, 5), rotations(seed + 7, 6)
    from_q = g.pairwise_quaternion_distance(g.matrix_to_quaternion(a), g.matrix_to_quaternion(b))
    from_r = g.geodesic_distance(a[:, None], b[None, :])
    assert torch.allclose(from_q, from_r, atol=1e-6)


@given(seeds)
def test_relative_rotation_identities(seed):
    r = rotations(seed, 3)
    r_ij, r_jk, r_ik = g.relative_rotation(r[0], r[1]), g.relative_rotation(r[1], r[2]), g.relative_rotation(r[0], r[2])
    assert torch.allclose(r_jk @ r_ij, r_ik, atol=1e-10)  # composition
    assert torch.allclose(g.relative_rotation(r[1], r[0]), r_ij.T, atol=1e-10)  # inverse
    assert torch.allclose(r_ij @ r[0], r[1], atol=1e-10)  # maps camera i to camera j
    table = g.pairwise_relative_rotations(r)
    assert torch.allclose(table[0, 2], r_ik, atol=1e-10)
    assert torch.allclose(table[1, 1], torch.eye(3, dtype=r.dtype), atol=1e-10)
    # Relative rotations do not change when the world is rotated.
    world = rotations(seed + 3, 1)[0]
    assert torch.allclose(g.relative_rotation(r[0] @ world, r[1] @ world), r_ij, atol=1e-10)


@given(seeds)
def test_relative_to_first_keeps_the_scene_and_makes_camera_one_canonical(seed):
    gen = torch.Generator().manual_seed(seed)
    r, t = rotations(seed, 4), torch.randn(4, 3, generator=gen, dtype=torch.float64)
    points = torch.randn(5, 3, generator=gen, dtype=torch.float64)
    r1, t1 = g.relative_to_first(r, t)
    assert torch.allclose(r1[0], torch.eye(3, dtype=r.dtype), atol=1e-10)
    assert torch.allclose(t1[0], torch.zeros(3, dtype=r.dtype), atol=1e-10)
    # A world point seen by camera i keeps its camera-i coordinates; its new world coordinates are camera 1's.
    in_cam1 = points @ r[0].T + t[0]
    for i in range(4):
        assert torch.allclose(points @ r[i].T + t[i], in_cam1 @ r1[i].T + t1[i], atol=1e-9)


@given(seeds, st.floats(min_value=0.1, max_value=10.0))
def test_umeyama_recovers_a_known_similarity(seed, scale):
    gen = torch.Generator().manual_seed(seed)
    source = torch.randn(10, 3, generator=gen, dtype=torch.float64)
    rotation, translation = rotations(seed, 1)[0], torch.randn(3, generator=gen, dtype=torch.float64)
    target = scale * source @ rotation.T + translation
    s, r, t = g.umeyama_alignment(source, target)
    assert abs(s.item() - scale) < 1e-8 * scale
    assert torch.allclose(r, rotation, atol=1e-8)
    assert torch.allclose(t, translation, atol=1e-7)
    assert torch.allclose(g.apply_similarity(s, r, t, source), target, atol=1e-7)


def test_umeyama_never_returns_a_reflection():
    source = torch.randn(8, 3, dtype=torch.float64)
    mirrored = source * torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    _, r, _ = g.umeyama_alignment(source, mirrored)
    assert abs(torch.linalg.det(r).item() - 1.0) < 1e-9


def test_camera_centre_projects_to_the_origin_of_its_camera():
    r, t = rotations(3, 4), torch.randn(4, 3, dtype=torch.float64)
    c = g.camera_centers(r, t)
    assert torch.allclose((r @ c.unsqueeze(-1)).squeeze(-1) + t, torch.zeros(4, 3, dtype=r.dtype), atol=1e-10)


def test_opencv_axes_x_right_y_down_z_forward():
    # A camera at (0, 0, -2) looking along +z with identity rotation: a point right of and below
    # the centre of view has positive x and y in camera coordinates, and positive depth.
    r, t = torch.eye(3), torch.tensor([0.0, 0.0, 2.0])
    k = torch.tensor([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    point = torch.tensor([0.5, 0.25, 0.0])
    cam = r @ point + t
    u, v, w = k @ cam
    assert cam[2] > 0
    assert u / w > 50
    assert v / w > 40


@given(seeds)
def test_pytorch3d_conversion_round_trip_and_projection_agree(seed):
    gen = torch.Generator().manual_seed(seed)
    r_cv, t_cv = rotations(seed, 3), torch.randn(3, 3, generator=gen, dtype=torch.float64)
    r_p3d, t_p3d = g.pytorch3d_from_opencv(r_cv, t_cv)
    back_r, back_t = g.opencv_from_pytorch3d(r_p3d, t_p3d)
    assert torch.allclose(back_r, r_cv, atol=1e-10)
    assert torch.allclose(back_t, t_cv, atol=1e-10)
    # Same camera: PyTorch3D's row-vector camera coordinates are OpenCV's with x and y negated.
    x = torch.randn(3, generator=gen, dtype=torch.float64)
    p3d_cam = x @ r_p3d[0] + t_p3d[0]
    cv_cam = r_cv[0] @ x + t_cv[0]
    assert np.allclose(p3d_cam.numpy(), (cv_cam * torch.tensor([-1.0, -1.0, 1.0], dtype=x.dtype)).numpy())


def test_random_rotations_are_rotations_and_cover_so3():
    r = g.random_rotations(20000, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    eye = torch.eye(3, dtype=r.dtype).expand_as(r)
    assert torch.allclose(r @ r.transpose(-1, -2), eye, atol=1e-10)
    assert torch.allclose(torch.linalg.det(r), torch.ones(len(r), dtype=r.dtype), atol=1e-10)
    # Haar measure: the angle to identity has density (1 - cos a) / pi, mean pi/2 + 2/pi.
    angles = g.geodesic_distance(r, eye)
    assert abs(angles.mean().item() - (math.pi / 2 + 2 / math.pi)) < 0.02


def test_geodesic_loss_has_finite_gradients_at_zero_and_pi():
    flip = torch.diag(torch.tensor([1.0, -1.0, -1.0]))  # 180 degrees about x
    for target in (torch.eye(3), flip):
        r = torch.eye(3, requires_grad=True)
        g.geodesic_loss(r, target).backward()
        assert torch.isfinite(r.grad).all()
    assert abs(g.geodesic_distance(torch.eye(3), flip).item() - math.pi) < 1e-6


def test_super_fibonacci_grid_covers_so3_more_evenly_than_random_samples():
    n = 2000
    grid = g.super_fibonacci_rotations(n, dtype=torch.float64)
    assert torch.allclose(torch.linalg.det(grid), torch.ones(n, dtype=grid.dtype), atol=1e-9)
    probes = g.random_rotations(500, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    q_probe = g.matrix_to_quaternion(probes)

    def coverage(rotations):
        return g.pairwise_quaternion_distance(q_probe, g.matrix_to_quaternion(rotations)).min(-1).values

    random = g.random_rotations(n, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    # Worst-case gap to the nearest grid rotation: a spread grid's is far below random sampling's.
    assert coverage(grid).max() < 0.8 * coverage(random).max()
    assert abs(coverage(grid).mean() - coverage(random).mean()) < 0.3 * coverage(random).mean()
