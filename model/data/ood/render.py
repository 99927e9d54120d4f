"""Rendering one OOD sequence and writing it in the CO3D v2 layout (the files of model/data/synth.py's write_frame).

The scene's draws (image orientation, the hand-held camera path of data v2, the layout, the SfM-like world frame)
come from the render's seed and the scene's name only, in one order, before any renderer runs: both renderers
render the very same scene. render.json beside the frames describes it, as data v2's does (its "scene" record
carries the backdrop style that `aden evaluate` splits results by).
"""

from __future__ import annotations

import json
import os
import time
import zlib
from dataclasses import asdict

import numpy as np

from model.data.capture import sample_trajectory
from model.data.co3d_format import sequence_record
from model.data.meshes import Mesh, load_mesh
from model.data.ood.labels import label_symmetry
from model.data.ood.layout import Layout, build_layout
from model.data.ood.plan import Job
from model.data.ood.sources import DATA_V2, OODObject, load_file_mesh
from model.data.ood.texturing import texture_ycb
from model.data.scene import sequence_seed
from model.data.symmetry import Symmetry
from model.data.synth import RenderSettings, _random_similarity, camera_stats, world_cameras, write_frame


def load_object(obj: OODObject, seed: int) -> tuple[Mesh, Symmetry, dict]:
    """(mesh, symmetry, description): training objects as data v2 loads and labels them; held-out ones loaded,
    YCB shapes textured (a draw of the seed and the object's name), and labelled by labels.py's rule."""
    if obj.group == "procedural":
        from model.data.procedural import procedural_object

        mesh, symmetry, _ = procedural_object(DATA_V2["seed"], obj.pool.procedural)  # type: ignore[union-attr,arg-type]
        return mesh, symmetry, {"label": "by construction (model/data/procedural.py)"}
    if obj.group == "catalogue":
        entry = obj.pool.entry  # type: ignore[union-attr]
        return load_mesh(entry, mtl_textures=True), entry.symmetry, {"label": "declared (model/data/meshes.py)"}
    mesh = load_file_mesh(obj)
    info = {"label": "rule of model/data/ood/labels.py"}
    if obj.group == "ycb":
        mesh, info["texture"] = texture_ycb(mesh, np.random.default_rng([seed, zlib.crc32(obj.name.encode()), 44]))
    return mesh, label_symmetry(mesh, seed), info


def draw_scene(job: Job, settings: RenderSettings, mesh: Mesh):
    """(width, height, K, R_obj, t_obj, layout, (R_world, t_world, object_to_world)) of the job's scene."""
    rng = np.random.default_rng(sequence_seed(settings.seed, job.scene.name))
    short = round(settings.long_side * 3 / 4)
    width, height = (settings.long_side, short) if rng.uniform() < 0.5 else (short, settings.long_side)
    k, r_obj, t_obj = sample_trajectory(rng, settings.frames, width, height, settings.capture)
    centres = -np.einsum("fji,fj->fi", r_obj, t_obj)
    layout = build_layout(rng, job.scene.name, job.scene.style, mesh, centres, width, height)
    world = world_cameras(r_obj, t_obj, *_random_similarity(rng))
    return width, height, k, r_obj, t_obj, layout, world


class OODWorker:
    """Renders jobs in one process: the training renderer and Mitsuba made on first use, the current object kept."""

    def __init__(self, settings: RenderSettings, spp: int) -> None:
        self.settings, self.spp = settings, spp
        self._gl = self._mitsuba = None
        self._object: tuple[str, Mesh, Symmetry, dict] | None = None

    def _load(self, obj: OODObject) -> tuple[Mesh, Symmetry, dict]:
        if self._object is None or self._object[0] != obj.name:
            if self._object is not None and self._gl is not None:
                self._gl.release(self._object[1].name)
            self._object = (obj.name, *load_object(obj, self.settings.seed))
        return self._object[1], self._object[2], self._object[3]

    def _frames(self, job: Job, layout: Layout, k, r_obj, t_obj, width: int, height: int):
        """(rgb, mask) uint8 of every frame by the job's renderer."""
        if job.renderer == "moderngl":
            if self._gl is None:
                from model.data.scene_renderer import SceneRenderer

                self._gl = SceneRenderer()
            centre = np.array([0.0, 0.0, (layout.room or {}).get("support_z", 0.0)])
            self._gl.prepare_shadows(layout.placed, layout.light, centre, 4.0)
            for i in range(len(r_obj)):
                rgb, mask = self._gl.render(
                    layout.placed, k, r_obj[i], t_obj[i], width, height, layout.light, layout.near, layout.far,
                    noise=self.settings.noise, seed=float(i + 1),
                )  # fmt: skip
                if layout.backdrop is not None:
                    rgb = np.where(mask[..., None] > 0, rgb, layout.backdrop[i])
                yield rgb, mask
            for placed in layout.placed[1:]:  # the scene's own meshes; the object stays loaded
                self._gl.release(placed.mesh.name)
            return
        if self._mitsuba is None:
            from model.data.ood.mitsuba_renderer import MitsubaRenderer

            self._mitsuba = MitsubaRenderer(self.spp)
        self._mitsuba.prepare(layout)
        for i in range(len(r_obj)):
            backdrop = layout.backdrop[i] if layout.backdrop is not None else None
            seed = (zlib.crc32(job.scene.name.encode()) + i) % 2**31  # Mitsuba's sample stream of this frame
            yield self._mitsuba.render(k, r_obj[i], t_obj[i], width, height, backdrop, seed=seed)

    def __call__(self, job: Job) -> dict:
        start, cpu_start = time.perf_counter(), time.process_time()
        mesh, symmetry, info = self._load(job.scene.obj)
        width, height, k, r_obj, t_obj, layout, (r_world, t_world, object_to_world) = draw_scene(
            job, self.settings, mesh
        )
        seq_dir = self.settings.out / job.category / job.scene.name
        (seq_dir / "images").mkdir(parents=True, exist_ok=True)
        (seq_dir / "masks").mkdir(parents=True, exist_ok=True)
        frames = []
        for i, (rgb, mask) in enumerate(self._frames(job, layout, k, r_obj, t_obj, width, height)):
            cameras = (r_world[i], t_world[i], k)
            name, obj = job.scene.name, job.scene.obj.name
            frames.append(write_frame(self.settings, job.category, name, i, rgb, mask, cameras, obj))
        return self._records(job, frames, symmetry, info, layout, object_to_world, (k, r_obj, t_obj, width, height),
                             (time.perf_counter() - start, time.process_time() - cpu_start))  # fmt: skip

    def _records(self, job: Job, frames, symmetry, info, layout, object_to_world, cameras, timing) -> dict:
        k, r_obj, t_obj, width, height = cameras
        obj, label = job.scene.obj, symmetry.record(object_to_world)
        description = {"object": obj.name, "group": obj.group, "held_out": obj.held_out, "source": obj.source, **info}
        sidecar = {
            **description,
            "category": job.category,
            "renderer": job.renderer,
            "half": job.scene.half,
            "split": job.split,
            "object_frame": "z up, bounding-box centre at the origin, bounding-sphere radius 1",
            "object_to_world": object_to_world.tolist(),
            "symmetry": {"object_frame": symmetry.record(), "world": label},
            "scene": layout.record,
            "light_world_frame": asdict(layout.light),
            "cameras_object_frame": {"K": k.tolist(), "R": r_obj.tolist(), "t": t_obj.tolist()},
            "seed": self.settings.seed,
            "spp": self.spp if job.renderer == "mitsuba" else None,
        }
        seq_dir = self.settings.out / job.category / job.scene.name
        (seq_dir / "render.json").write_text(json.dumps(sidecar, indent=1))
        record = sequence_record(job.scene.name, job.category, quality=1.0)
        record.update({"symmetry": label, "object": obj.name, "source": obj.group, "half": job.scene.half})
        return {
            "category": job.category,
            "split": job.split,
            "name": job.scene.name,
            "object": obj.name,
            "group": obj.group,
            "half": job.scene.half,
            "renderer": job.renderer,
            "style": job.scene.style,
            "symmetry": symmetry.kind,
            "frames": frames,
            "sequence": record,
            "stats": camera_stats(r_obj, t_obj, k, width, height),
            "seconds": timing[0],
            "cpu_seconds": timing[1],
            "pid": os.getpid(),
        }
