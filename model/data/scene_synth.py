"""Rendering one data-v2 sequence: an object in a scene (model/data/scene.py), captured along a hand-held path.

The cameras, the SfM-like world frame and the files are those of synth.py (renderer v1); what changes is
what the camera sees: a support, a surround and props rendered by the same camera, a light fixed in the
room, the object's symmetry label in the sequence annotation (axis in the world frame), and render.json
describing the scene (in the object frame; object_to_world maps it to the annotations' world).
"""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np

from model.data.capture import Background, sample_trajectory
from model.data.co3d_format import sequence_record
from model.data.meshes import Mesh, load_mesh
from model.data.pool import SceneJob
from model.data.scene import PropBank, SceneConfig, build_scene, sample_style, sequence_seed
from model.data.scene_renderer import SceneRenderer
from model.data.symmetry import Symmetry
from model.data.synth import RenderSettings, _random_similarity, camera_stats, world_cameras, write_frame


def _flat_backdrop(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A plain backdrop with a soft vertical gradient (a studio sweep), uint8 (H, W, 3)."""
    top, bottom = rng.uniform(0.1, 0.95, 3), rng.uniform(0.1, 0.95, 3)
    s = np.linspace(0.0, 1.0, height)[:, None, None]
    colour = (1 - s) * top + s * (0.6 * top + 0.4 * bottom)
    return (np.broadcast_to(colour, (height, width, 3)) * 255 + 0.5).astype(np.uint8)


def render_scene_sequence(
    job: SceneJob,
    settings: RenderSettings,
    scene_config: SceneConfig,
    renderer: SceneRenderer,
    mesh: Mesh,
    symmetry: Symmetry,
    props: PropBank,
) -> dict:
    """Renders and writes one sequence; returns its annotation records and camera statistics."""
    rng = np.random.default_rng(sequence_seed(settings.seed, job.name))
    short = round(settings.long_side * 3 / 4)
    width, height = (settings.long_side, short) if rng.uniform() < 0.5 else (short, settings.long_side)
    n = settings.frames
    k, r_obj, t_obj = sample_trajectory(rng, n, width, height, settings.capture)
    centres = -np.einsum("fji,fj->fi", r_obj, t_obj)
    style = sample_style(rng, scene_config)
    layout = build_scene(rng, job.name, mesh, centres, style, scene_config, props)
    backdrop = None
    if style == "photo":
        background = Background(rng, width, height)
        backdrop = [(background.frame(i / n) * 255 + 0.5).astype(np.uint8) for i in range(n)]
    elif style == "flat":
        backdrop = [_flat_backdrop(rng, width, height)] * n
    r_world, t_world, object_to_world = world_cameras(r_obj, t_obj, *_random_similarity(rng))
    category = job.obj.category
    seq_dir = settings.out / category / job.name
    (seq_dir / "images").mkdir(parents=True, exist_ok=True)
    (seq_dir / "masks").mkdir(parents=True, exist_ok=True)
    renderer.prepare_shadows(layout.placed, layout.light, layout.shadow_centre, layout.shadow_half)
    frames = []
    for i in range(n):
        rgb, mask = renderer.render(
            layout.placed, k, r_obj[i], t_obj[i], width, height, layout.light, layout.near, layout.far,
            noise=settings.noise, seed=float(i + 1),
        )  # fmt: skip
        if backdrop is not None:
            rgb = np.where(mask[..., None] > 0, rgb, backdrop[i])
        cameras = (r_world[i], t_world[i], k)
        frames.append(write_frame(settings, category, job.name, i, rgb, mask, cameras, job.obj.name))
    for placed in layout.placed:  # the sequence's own support and surround; the object and props stay loaded
        if placed.mesh.name.startswith(job.name + "/"):
            renderer.release(placed.mesh.name)
    label = symmetry.record(object_to_world)
    source = (
        {"procedural": {"seed": settings.seed, "index": job.obj.procedural}}
        if job.obj.procedural is not None
        else {"mesh_files": [str(f) for f in job.obj.entry.files]}  # type: ignore[union-attr]
    )
    sidecar = {
        "object": job.obj.name,
        "category": category,
        "unseen": job.obj.unseen,
        "split": job.split,
        **source,
        "object_frame": "z up, bounding-box centre at the origin, bounding-sphere radius 1",
        "object_to_world": object_to_world.tolist(),
        "symmetry": {"object_frame": symmetry.record(), "world": label},
        "scene": layout.record,
        "light_world_frame": asdict(layout.light),
        "cameras_object_frame": {"K": k.tolist(), "R": r_obj.tolist(), "t": t_obj.tolist()},
        "seed": settings.seed,
    }
    (seq_dir / "render.json").write_text(json.dumps(sidecar, indent=1))
    record = sequence_record(job.name, category, quality=1.0)
    record.update(
        {"symmetry": label, "object": job.obj.name, "source": "procedural" if "procedural" in source else "catalogue"}
    )
    return {
        "category": category,
        "split": job.split,
        "name": job.name,
        "object": job.obj.name,
        "unseen": job.obj.unseen,
        "style": style,
        "symmetry": symmetry.kind,
        "frames": frames,
        "sequence": record,
        "stats": camera_stats(r_obj, t_obj, k, width, height),
    }


class SceneWorker:
    """Renders jobs in one process, keeping the current object's mesh, the props and shared textures loaded."""

    def __init__(self, settings: RenderSettings, scene_config: SceneConfig) -> None:
        self.settings, self.scene_config = settings, scene_config
        self.renderer = SceneRenderer()
        self.props = PropBank()
        self.mesh: Mesh | None = None
        self.symmetry = Symmetry()
        self.object = ""

    def _load(self, job: SceneJob) -> None:
        from model.data.procedural import procedural_object

        if self.mesh is not None:
            self.renderer.release(self.mesh.name)
        if job.obj.procedural is not None:
            self.mesh, self.symmetry, _ = procedural_object(self.settings.seed, job.obj.procedural)
        else:
            entry = job.obj.entry
            self.mesh, self.symmetry = load_mesh(entry, mtl_textures=True), entry.symmetry  # type: ignore[union-attr]
        self.object = job.obj.name

    def __call__(self, job: SceneJob) -> dict:
        if self.mesh is None or self.object != job.obj.name:
            self._load(job)
        return render_scene_sequence(
            job,
            self.settings,
            self.scene_config,
            self.renderer,
            self.mesh,
            self.symmetry,
            self.props,  # type: ignore[arg-type]
        )
