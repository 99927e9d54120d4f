"""Data v2's scenes: the support, the surround and the object land where the SAVED cameras project them;
renders are deterministic by seed; symmetry labels travel to the loader and the evaluation.

Cameras are parsed with PyTorch3D's definitions written out (tests/data/test_render_convention.py), so a shared
sign error of model.data's converters cannot cancel out. Scenes are rendered in probe colours (one plain unlit
colour per role: support red, floor blue, surround green), so a projected point's pixel tells which part it hit.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from model.cli import main
from model.data.co3d import CO3DDataset
from model.data.co3d_format import read_jgz
from model.data.scene import PROBE_COLOURS, SceneConfig
from tests.data.test_render_convention import _project_p3d

PROBE = SceneConfig(style_shares=(1.0, 0.0, 0.0), probe_colours=True)


def _render_probe(out, table: bool, name: str = "proc_000003"):
    """One probe-coloured sequence of a procedural object, written by the data-v2 writer."""
    from model.data.capture import SCENE_CAPTURE
    from model.data.pool import PoolObject, SceneJob
    from model.data.scene_synth import SceneWorker
    from model.data.synth import RenderSettings

    settings = RenderSettings(out, seed=5, frames=4, long_side=128, capture=SCENE_CAPTURE)
    config = SceneConfig(style_shares=(1.0, 0.0, 0.0), probe_colours=True, table_probability=float(table))
    job = SceneJob(PoolObject(name, "proc_test", False, procedural=int(name[-6:])), f"{name}_0000", "train")
    result = SceneWorker(settings, config)(job)
    sidecar = json.loads((out / "proc_test" / job.name / "render.json").read_text())
    return result, sidecar


def _pixels(out, record, points_world):
    hw = record["image"]["size"]
    uv = _project_p3d(points_world, record["viewpoint"], hw)
    image = np.asarray(Image.open(out / record["image"]["path"]), dtype=np.float64)
    mask = np.asarray(Image.open(out / record["mask"]["path"]), dtype=np.float64) / 255.0
    cols, rows = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    in_front = (points_world @ np.array(record["viewpoint"]["R"]) + record["viewpoint"]["T"])[:, 2] > 0
    inside = in_front & (rows >= 1) & (rows < hw[0] - 1) & (cols >= 1) & (cols < hw[1] - 1)
    return image, mask, rows, cols, inside


def _to_world(sidecar, points):
    m = np.array(sidecar["object_to_world"])
    return points @ m[:3, :3].T + m[:3, 3]


def _hits(out, result, sidecar, points_obj, colour, wrong=False):
    """Share of the visible, unmasked projected points whose pixel has `colour`, and how many were checked."""
    hits, checked = 0, 0
    for record in result["frames"]:
        if wrong:  # reading CO3D's R as an OpenCV rotation
            record = dict(record, viewpoint=dict(record["viewpoint"], R=np.array(record["viewpoint"]["R"]).T.tolist()))
        image, mask, rows, cols, inside = _pixels(out, record, _to_world(sidecar, points_obj))
        for r, c in zip(rows[inside], cols[inside], strict=True):
            if mask[r - 1 : r + 2, c - 1 : c + 2].max() > 0:
                continue  # behind the object
            checked += 1
            hits += np.abs(image[r, c] - colour).max() < 60  # JPEG and sensor noise
    return hits / max(checked, 1), checked


@pytest.mark.parametrize("table", [True, False])
def test_support_and_surround_land_where_the_saved_cameras_project_them(tmp_path, table):
    result, sidecar = _render_probe(tmp_path, table)
    scene = sidecar["scene"]
    z = scene["support_z"]
    # Points on the support around the object, well inside the table top if there is one.
    if table:
        lo, hi = np.array(scene["table"]["min"][:2]), np.array(scene["table"]["max"][:2])
        grid = np.stack(np.meshgrid(np.linspace(0.1, 0.9, 12), np.linspace(0.1, 0.9, 12)), -1).reshape(-1, 2)
        support = np.c_[lo + grid * (hi - lo), np.full(len(grid), z)]
    else:
        a, r = np.meshgrid(np.linspace(0, 2 * np.pi, 24, endpoint=False), np.linspace(1.3, 3.0, 6))
        support = np.c_[r.ravel() * np.cos(a.ravel()), r.ravel() * np.sin(a.ravel()), np.full(a.size, z)]
    colour = PROBE_COLOURS["support" if table else "floor"]
    share, checked = _hits(tmp_path, result, sidecar, support, colour)
    assert checked > 100, checked
    assert share > 0.97, share
    # Wall points above the support's plane: the cameras are above it too, so nothing but the object can stand
    # between them and a camera (the mask tells where the object is).
    radius, sides, (_, z_top) = scene["surround"]["radius"], scene["surround"]["sides"], scene["surround"]["z"]
    apothem = radius * np.cos(np.pi / sides)
    a, h = np.meshgrid(
        np.linspace(0, 2 * np.pi, 90, endpoint=False), np.linspace(z + 0.1 * (z_top - z), z_top - 0.3, 8)
    )
    wall = np.c_[0.97 * apothem * np.cos(a.ravel()), 0.97 * apothem * np.sin(a.ravel()), h.ravel()]
    share, checked = _hits(tmp_path, result, sidecar, wall, PROBE_COLOURS["surround"])
    assert checked > 20, checked
    assert share > 0.97, share
    if table:  # a finite table top: the classic mistake (CO3D's R read as OpenCV's) misses it (the floor is everywhere)
        wrong, _ = _hits(tmp_path, result, sidecar, support, colour, wrong=True)
        assert wrong < 0.8, wrong


def test_the_mask_is_the_object_alone_and_its_vertices_land_on_it(tmp_path):
    from model.data.procedural import procedural_object

    result, sidecar = _render_probe(tmp_path, table=True)
    mesh, _, _ = procedural_object(5, 3)
    vertices = mesh.vertices.astype(np.float64)
    above = vertices[:, 2] > sidecar["scene"]["support_z"] + 0.01  # the object is sunk a hair into its support
    for record in result["frames"]:
        hw = record["image"]["size"]
        uv = _project_p3d(_to_world(sidecar, vertices), record["viewpoint"], hw)
        mask = np.asarray(Image.open(tmp_path / record["mask"]["path"]), dtype=np.float64) / 255.0
        cols, rows = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        assert ((rows >= 0) & (rows < hw[0]) & (cols >= 0) & (cols < hw[1])).all()
        dilated = np.maximum.reduce([np.roll(mask, (dy, dx), (0, 1)) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
        # 1% slack: a procedural fin or knob can be thinner than a pixel at 128 px, and rasterises to nothing.
        assert (dilated[rows[above], cols[above]] > 0).mean() > 0.99
        ys, xs = np.nonzero(mask > 0.5)
        assert np.allclose([xs.min(), ys.min()], uv.min(0), atol=1.5)
        assert np.allclose([xs.max() + 1, ys.max() + 1], uv.max(0), atol=1.5)
        image = np.asarray(Image.open(tmp_path / record["image"]["path"]), dtype=np.float64)
        # Outside the mask: the scene's probe colours (or the plain ceiling), never the object.
        assert mask.mean() < 0.5
        assert image[mask == 0].std() > 10


TINY = ["--frames", "3", "--size", "64", "--sequences-per-object", "2", "--no-progress"]
POOL = ["--objects", "duck", "white_bowl", "proc_000000", "proc_000001", "proc_000002", "--procedural", "3"]


@pytest.mark.slow  # the default suite's 6-minute budget; `make test-slow` runs it
def test_same_seed_same_bytes_other_seed_other_scene(tmp_path):
    for name, extra in (("a", ["--workers", "2"]), ("b", ["--workers", "1"]), ("c", ["--workers", "1", "--seed", "1"])):
        assert main(["render", str(tmp_path / name), *POOL, *TINY, *extra]) == 0
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert any(p.suffix == ".jpg" for p in files)
    for rel in files:
        if rel.name.startswith("dataset_card"):
            continue  # timings
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    a = read_jgz(tmp_path / "a" / "toy" / "frame_annotations.jgz")
    c = read_jgz(tmp_path / "c" / "toy" / "frame_annotations.jgz")
    assert a[0]["viewpoint"]["R"] != c[0]["viewpoint"]["R"]
    card = json.loads((tmp_path / "a" / "dataset_card.json").read_text())
    assert card["look"] == "scene"
    # 2 sequences of each catalogue mesh (their second in test_seen), one of each procedural object, a second one
    # (in test_seen) for those training procedural objects that drew it.
    seen_procedural = card["pool"]["test_seen"]["sequences"] - 2
    assert card["num_sequences"] == 2 + 2 + 3 + seen_procedural
    assert sum(card["pool"][s]["sequences"] for s in ("train", "val", "test", "test_seen")) == card["num_sequences"]


def test_symmetry_labels_reach_the_loader_in_world_and_camera_frames(tmp_path):
    from model.evaluation.metrics import pairwise_rotation_errors, pairwise_symmetric_rotation_errors

    assert main(["render", str(tmp_path), *POOL, *TINY, "--workers", "1"]) == 0
    sequences = read_jgz(tmp_path / "bowl" / "sequence_annotations.jgz")
    assert sequences[0]["symmetry"]["kind"] == "continuous"
    assert read_jgz(tmp_path / "toy" / "sequence_annotations.jgz")[0]["symmetry"]["kind"] == "none"
    sidecar = json.loads((tmp_path / "bowl" / sequences[0]["sequence_name"] / "render.json").read_text())
    axis_world = np.array(sidecar["object_to_world"])[:3, :3] @ [0, 0, 1.0]
    assert np.allclose(sequences[0]["symmetry"]["axis"], axis_world / np.linalg.norm(axis_world), atol=1e-9)
    ds = CO3DDataset(tmp_path, ["bowl"], split="train", image_size=32, num_images=3, jitter=False, fixed_orders=False)
    item = ds.get_set(0, [0, 1, 2])
    cams = sidecar["cameras_object_frame"]
    r_obj = torch.tensor(cams["R"], dtype=torch.float64)
    # The axis in each camera is the object's z seen from that camera (the world frame cancels out).
    assert torch.allclose(item["symmetry_axes"].double(), r_obj[:, :, 2], atol=1e-5)
    # A prediction turned about the bowl's axis, by another angle in each camera, is right up to the symmetry:
    # R_k Rot(world axis, g_k) = Rot(camera-k axis, g_k) R_k.
    import roma

    gt = item["rotations"].double()
    angles = torch.tensor([0.0, 1.0, 2.5], dtype=torch.float64)
    turns = roma.rotvec_to_rotmat(item["symmetry_axes"].double() * angles[:, None])
    predicted = turns @ gt
    predicted = predicted.float()
    assert pairwise_rotation_errors(predicted, gt.float()).max() > 10
    aware = pairwise_symmetric_rotation_errors(predicted, gt.float(), item["symmetry"], item["symmetry_axes"])
    assert aware.max() < 0.05


def test_procedural_symmetries_hold_by_construction():
    from scipy.spatial import cKDTree

    from model.data.procedural import procedural_object

    checked = {"continuous": 0, "k-fold": 0, "spherical": 0}
    for index in range(80):
        mesh, symmetry, _ = procedural_object(3, index)
        if symmetry.kind == "none":
            continue
        points = mesh.vertices.astype(np.float64)
        angle = 2 * np.pi / symmetry.order if symmetry.kind == "k-fold" else 1.0
        c, s = np.cos(angle), np.sin(angle)
        turned = points @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T
        # Every turned vertex lies near the surface (a vertex, within a facet of a 40-gon revolution).
        assert cKDTree(points).query(turned)[0].max() < 0.1, (index, symmetry)
        checked[symmetry.kind] += 1
    assert checked["continuous"] > 3
    assert checked["k-fold"] > 3


def test_splits_are_by_object_and_hold_out_categories():
    from model.data.meshes import catalogue
    from model.data.pool import assign_splits, catalogue_objects, plan_scene_jobs, procedural_objects
    from model.data.procedural import UNSEEN_CATEGORIES

    objects = catalogue_objects(catalogue(extra=True)) + procedural_objects(0, 600)
    splits = assign_splits(objects, 0)
    jobs = plan_scene_jobs(objects, splits, 3)
    by_object: dict[str, set] = {}
    for job in jobs:
        by_object.setdefault(job.obj.name, set()).add(job.split)
    assert all(len(s) == 1 for s in by_object.values())
    assert {splits[o.name] for o in objects if o.unseen} == {"test"}
    assert {o.category for o in objects if o.unseen} >= set(UNSEEN_CATEGORIES)
    seen_proc = [splits[o.name] for o in objects if o.procedural is not None and not o.unseen]
    assert 0.8 < seen_proc.count("train") / len(seen_proc) < 0.9
    assert seen_proc.count("val") > 5
    seen_test = {o.category for o in objects if not o.unseen and splits[o.name] == "test"}
    assert {"bowl", "mug", "proc_box"} <= seen_test  # held-out instances of seen categories
    assert len({o.name for o in objects}) == len(objects)


def test_evaluate_reports_well_posed_and_symmetric_objects_apart(tmp_path):
    from model.aden import ADen
    from model.config import cpu
    from model.evaluation.evaluate import evaluate
    from model.evaluation.report import markdown_table
    from model.inference import PosePredictor

    assert main(["render", str(tmp_path), *POOL, *TINY, "--workers", "1"]) == 0
    torch.manual_seed(0)
    predictor = PosePredictor(ADen(cpu().model.replace(pretrained_backbone=False, image_size=64, num_hypotheses=20)))
    # duck and white_bowl are the only objects of their categories here, so both are in train (their first
    # sequence) and test_seen (their second, a new sequence of a trained object).
    for split in ("train", "test_seen"):
        results = evaluate(predictor, tmp_path, ["toy", "bowl"], (2, 3), num_orders=2, progress=False, split=split)
        classes = results["symmetry"]["seen"]
        assert set(classes) == {"well-posed", "symmetric"}
        for cls in classes.values():
            assert cls[3]["sets"] == 1 * 2  # 1 sequence x 2 orders
    for cls in classes.values():
        row = cls[3]
        assert {"rot_acc@15", "sym_rot_acc@15", "prior_rot_acc@15", "prior_sym_rot_acc@15"} <= set(row)
    well, symmetric = classes["well-posed"][3], classes["symmetric"][3]
    assert well["sym_rot_acc@15"] == well["rot_acc@15"]  # no symmetry: the two errors are one
    for row in (well, symmetric):  # the modes' figures (issue 21), shares in percent
        assert 0 <= row["modes_sym_acc@15"] <= 100
        assert 0 <= row["mode_coverage"] <= 100
        assert 0 <= row["symmetric_flagged"] <= 100
    styles = set(results["by_gap_backdrop"]["seen"])  # read from each sequence's render.json
    assert styles
    assert styles <= {"room", "photo", "flat"}
    assert symmetric["sym_rot_acc@15"] >= symmetric["rot_acc@15"]
    table = markdown_table(json.loads(json.dumps(results)))
    assert "symmetric objects" in table
    assert "prior_rot_acc@15" in table
    # One class only (a large sample of the symmetric objects): the bowl's sequence is kept, the duck's is not.
    alone = evaluate(
        predictor, tmp_path, ["toy", "bowl"], (3,), num_orders=2, progress=False, split="test_seen",
        symmetry_classes=("symmetric",),
    )  # fmt: skip
    assert set(alone["symmetry"]["seen"]) == {"symmetric"}
    assert set(alone["per_category"]) == {"bowl"}  # the toy category has no symmetric sequence left to score
    assert alone["symmetry"]["seen"]["symmetric"][3] == symmetric


def test_test_seen_holds_new_sequences_of_training_objects_only():
    from model.data.meshes import catalogue
    from model.data.pool import assign_splits, catalogue_objects, plan_scene_jobs, procedural_objects

    objects = catalogue_objects(catalogue(extra=True)) + procedural_objects(0, 600)
    splits = assign_splits(objects, 0)
    jobs = plan_scene_jobs(objects, splits, 3, seen_fraction=0.2, seed=0)
    seen = [job for job in jobs if job.split == "test_seen"]
    assert seen, "no test_seen sequences"
    assert {splits[job.obj.name] for job in seen} == {"train"}  # only objects that are trained on
    trained = {job.name for job in jobs if job.split == "train"}
    for job in seen:  # a new sequence: another name, and its object has a training sequence
        assert job.name not in trained
        assert any(name.startswith(job.obj.name + "_") for name in trained)
    procedural_train = [o for o in objects if o.procedural is not None and splits[o.name] == "train"]
    share = sum(job.obj.procedural is not None for job in seen) / len(procedural_train)
    assert 0.12 < share < 0.28
    # Without it, the plan is what it was: one split per object.
    assert all(job.split != "test_seen" for job in plan_scene_jobs(objects, splits, 3))
