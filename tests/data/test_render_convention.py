"""The convention check: render real meshes headlessly, parse the SAVED CO3D cameras back, project known 3D points.

Cameras are parsed with PyTorch3D's definitions written out here (X_cam = X @ R + T, axes x left / y up,
ndc_isotropic), not with model.data's converter, so a shared sign error cannot cancel out. A wrong
convention is shown to fail the same checks, so the checks cannot pass by accident.
"""

from __future__ import annotations

import functools
import gzip
import json

import numpy as np
import pytest
import torch
from PIL import Image

from model.cli import main
from model.data.cameras import normalize_cameras
from model.data.co3d import CO3DDataset
from model.data.meshes import catalogue, load_mesh

OBJECTS = ["textured_sphere_smooth", "soccerball", "white_yellow_mug"]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("render") / "co3d"
    argv = ["render", str(out), "--look", "v1", "--objects", *OBJECTS, "--sequences-per-object", "2", "--frames", "5"]
    assert main([*argv, "--size", "128", "--workers", "1", "--seed", "3", "--no-progress"]) == 0
    return out


def _frames(out, category):
    with gzip.open(out / category / "frame_annotations.jgz", "rt") as f:
        return json.load(f)


def _project_p3d(points, vp, hw):
    """World points (P, 3) -> pixels (P, 2) the PyTorch3D way: row vectors, NDC x left / y up, isotropic."""
    assert vp["intrinsics_format"] == "ndc_isotropic"
    xc = points @ np.array(vp["R"]) + np.array(vp["T"])
    ndc = np.array(vp["focal_length"]) * xc[:, :2] / xc[:, 2:] + np.array(vp["principal_point"])
    h, w = hw
    return np.array([w, h]) / 2 - ndc * min(w, h) / 2


@functools.cache
def _object_vertices(name):
    entry = next(e for e in catalogue() if e.name == name)
    return load_mesh(entry).vertices.astype(np.float64)


def _object_points(out, record):
    """(centre (3,), mesh vertices (V, 3)) of the sequence's object, in its saved world frame."""
    sidecar = json.loads((out / record["image"]["path"]).parent.parent.joinpath("render.json").read_text())
    m = np.array(sidecar["object_to_world"])
    vertices = _object_vertices(sidecar["object"])
    return m[:3, 3], vertices @ m[:3, :3].T + m[:3, 3]


def _mask(out, record):
    return np.asarray(Image.open(out / record["mask"]["path"]), dtype=np.float64) / 255.0


def _centroid(mask):
    ii, jj = np.mgrid[: mask.shape[0], : mask.shape[1]]
    return np.array([((jj + 0.5) * mask).sum(), ((ii + 0.5) * mask).sum()]) / mask.sum()


def test_sphere_centre_projects_onto_mask_centroid(rendered):
    records = _frames(rendered, "ball")
    assert len(records) == 2 * 2 * 5
    errors, wrong = [], []
    for record in records:
        centre, _ = _object_points(rendered, record)
        hw = record["image"]["size"]
        mask = _mask(rendered, record)
        assert mask.shape == tuple(hw)
        assert mask.sum() > 50
        errors.append(np.linalg.norm(_project_p3d(centre[None], record["viewpoint"], hw)[0] - _centroid(mask)))
        # The classic mistake: reading CO3D's R as an OpenCV column-vector rotation.
        vp_wrong = dict(record["viewpoint"], R=np.array(record["viewpoint"]["R"]).T.tolist())
        wrong.append(np.linalg.norm(_project_p3d(centre[None], vp_wrong, hw)[0] - _centroid(mask)))
    assert max(errors) < 2.0, errors
    assert min(wrong) > 2.0, wrong


def test_mesh_vertices_land_on_the_rendered_object(rendered):
    for record in _frames(rendered, "mug"):
        _, vertices = _object_points(rendered, record)
        hw = record["image"]["size"]
        mask = _mask(rendered, record)
        uv = _project_p3d(vertices, record["viewpoint"], hw)
        cols, rows = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        inside = (rows >= 0) & (rows < hw[0]) & (cols >= 0) & (cols < hw[1])
        assert inside.all(), "vertices project outside the image"
        # Every surface point, hidden or not, projects into the silhouette (1 px slack for edge pixels).
        dilated = np.maximum.reduce([np.roll(mask, (dy, dx), (0, 1)) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
        assert (dilated[rows, cols] > 0).mean() > 0.995
        # The silhouette's extent is the projected vertices' extent.
        ys, xs = np.nonzero(mask > 0.5)
        assert np.allclose([xs.min(), ys.min()], uv.min(0), atol=1.5)
        assert np.allclose([xs.max() + 1, ys.max() + 1], uv.max(0), atol=1.5)
        # Reading CO3D's R as an OpenCV rotation puts most vertices off the object.
        vp_wrong = dict(record["viewpoint"], R=np.array(record["viewpoint"]["R"]).T.tolist())
        uv_wrong = np.floor(_project_p3d(vertices, vp_wrong, hw)).astype(int)
        ok = (uv_wrong[:, 1] >= 0) & (uv_wrong[:, 1] < hw[0]) & (uv_wrong[:, 0] >= 0) & (uv_wrong[:, 0] < hw[1])
        hits = np.zeros(len(uv_wrong), dtype=bool)
        hits[ok] = dilated[uv_wrong[ok, 1], uv_wrong[ok, 0]] > 0
        assert hits.mean() < 0.9


def test_loader_relative_poses_equal_the_renderers(rendered):
    for category, split in (("ball", "test"), ("mug", "train")):
        ds = CO3DDataset(
            rendered, [category], split=split, image_size=32, num_images=5, jitter=False, fixed_orders=False
        )
        assert len(ds) == 4 if category == "ball" else len(ds) == 2
        for s, entry in enumerate(ds.sequences):
            item = ds.get_set(s, [3, 0, 4, 1])
            sidecar = json.loads((rendered / category / entry.name / "render.json").read_text())
            cams = sidecar["cameras_object_frame"]
            r = torch.tensor(cams["R"], dtype=torch.float64)[[3, 0, 4, 1]]
            t = torch.tensor(cams["t"], dtype=torch.float64)[[3, 0, 4, 1]]
            r_ref, t_ref, _, _ = normalize_cameras(r, t)  # the renderer's cameras, before the SfM-like frame
            assert torch.allclose(item["rotations"].double(), r_ref, atol=1e-5)
            assert torch.allclose(item["translations"].double(), t_ref, atol=1e-4)
            assert torch.allclose(item["rotations"][0], torch.eye(3), atol=1e-5)
            assert item["translations"][0].norm().item() == pytest.approx(1.0, abs=1e-5)
            k = torch.tensor(cams["K"], dtype=torch.float32)
            assert torch.allclose(item["intrinsics"], k.expand(4, 3, 3), atol=1e-3)
            assert item["images"].shape == (4, 3, 32, 32)
