"""Rendering one CO3D-like sequence and writing it in the CO3D v2 layout.

A sequence is one object of the catalogue, captured along a sampled hand-held path (capture.py) and
rendered headlessly (renderer.py). Its cameras are saved the way CO3D saves SfM cameras: in an
arbitrary world frame (a random similarity of the object frame, as SfM fixes none), as PyTorch3D
R, T with NDC intrinsics (co3d_format.py). `render.json` beside the frames keeps what a CO3D capture
does not have and the tests need: the object-to-world transform and the mesh it came from.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from model.data.capture import Background, CaptureConfig, sample_light, sample_trajectory
from model.data.co3d_format import co3d_viewpoint, frame_record, sequence_record
from model.data.meshes import CatalogueEntry, Mesh, load_mesh
from model.data.renderer import Renderer


@dataclass(frozen=True)
class RenderSettings:
    """What every sequence of one `aden render` run shares."""

    out: Path
    seed: int = 0
    frames: int = 30  # per sequence; sets of up to 10 are sampled from them, test orders take the first N <= 8
    long_side: int = 256  # pixels; sequences are landscape or portrait 4:3, as phone videos
    msaa: int = 0  # multisamples: 4 gives soft mask edges and no jaggies, at about twice the render time
    jpeg_quality: int = 92
    noise: float = 0.01  # sensor noise std (of [0, 1] intensities)
    capture: CaptureConfig = field(default_factory=CaptureConfig)


@dataclass(frozen=True)
class SequenceJob:
    """One sequence to render: which object, its name, and the split it goes to."""

    entry: CatalogueEntry
    name: str
    split: str


def plan_jobs(
    entries: list[CatalogueEntry], sequences_per_object: int, test_fraction: float, seed: int
) -> list[SequenceJob]:
    """Sequence names and splits. Unseen categories go to "test" only; each seen object gives
    round(test_fraction * K) of its K sequences to "test" (chosen by the seed) and the rest to "train"."""
    jobs = []
    for entry in entries:
        rng = np.random.default_rng([seed, zlib.crc32(entry.name.encode())])
        n_test = sequences_per_object if entry.unseen else round(test_fraction * sequences_per_object)
        test = set(rng.permutation(sequences_per_object)[:n_test].tolist())
        for k in range(sequences_per_object):
            jobs.append(SequenceJob(entry, f"{entry.name}_{k:04d}", "test" if k in test else "train"))
    return jobs


def _random_similarity(rng: np.random.Generator) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, Q, o): X_world = s Q X_object + o, an SfM-like arbitrary frame."""
    q = rng.normal(size=4)
    x, y, z, w = q / np.linalg.norm(q)
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    return float(np.exp(rng.uniform(np.log(0.2), np.log(5.0)))), rot, rng.normal(0, 3.0, 3)


def render_sequence(job: SequenceJob, settings: RenderSettings, renderer: Renderer, mesh: Mesh) -> dict:
    """Renders and writes one sequence; returns its annotation records and camera statistics."""
    rng = np.random.default_rng([settings.seed, zlib.crc32(job.name.encode())])
    short = round(settings.long_side * 3 / 4)
    width, height = (settings.long_side, short) if rng.uniform() < 0.5 else (short, settings.long_side)
    n = settings.frames
    k, r_obj, t_obj = sample_trajectory(rng, n, width, height, settings.capture)
    light = sample_light(rng)
    background = Background(rng, width, height)
    r_world, t_world, object_to_world = world_cameras(r_obj, t_obj, *_random_similarity(rng))
    category = job.entry.category
    seq_dir = settings.out / category / job.name
    (seq_dir / "images").mkdir(parents=True, exist_ok=True)
    (seq_dir / "masks").mkdir(parents=True, exist_ok=True)
    frames = []
    for i in range(n):
        colour, coverage = renderer.render(mesh, k, r_obj[i], t_obj[i], width, height, light=light)
        bg = background.frame(i / n)
        image = colour + (1.0 - coverage[..., None]) * bg
        image = image + settings.noise * rng.standard_normal(image.shape, dtype=np.float32)
        rgb = (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)
        mask = (coverage * 255 + 0.5).astype(np.uint8)
        cameras = (r_world[i], t_world[i], k)
        mass = float(coverage.sum())
        frames.append(write_frame(settings, category, job.name, i, rgb, mask, cameras, job.entry.name, mass))
    sidecar = {
        "object": job.entry.name,
        "category": category,
        "unseen": job.entry.unseen,
        "split": job.split,
        "mesh_files": [str(f) for f in job.entry.files],
        "object_frame": "z up, bounding-box centre at the origin, bounding-sphere radius 1",
        "object_to_world": object_to_world.tolist(),
        "light": asdict(light),
        # The renderer's own cameras (OpenCV, object frame), before the SfM-like world frame was applied.
        "cameras_object_frame": {"K": k.tolist(), "R": r_obj.tolist(), "t": t_obj.tolist()},
        "seed": settings.seed,
    }
    (seq_dir / "render.json").write_text(json.dumps(sidecar, indent=1))
    return {
        "category": category,
        "split": job.split,
        "name": job.name,
        "frames": frames,
        "sequence": sequence_record(job.name, category, quality=1.0),
        "stats": camera_stats(r_obj, t_obj, k, width, height),
    }


def write_frame(
    settings: RenderSettings,
    category: str,
    sequence: str,
    index: int,
    rgb: np.ndarray,
    mask: np.ndarray,
    cameras: tuple[np.ndarray, np.ndarray, np.ndarray],
    object_name: str,
    mass: float | None = None,
) -> dict:
    """Saves frame `index` (0-based; CO3D numbers from 1) as JPEG + PNG mask; returns its annotation record.

    `cameras`: the world (saved) OpenCV R, t and pixel K of the frame; `mass`: the mask's sum (default: of `mask`).
    """
    number = index + 1
    height, width = mask.shape
    image_path = f"{category}/{sequence}/images/frame{number:06d}.jpg"
    mask_path = f"{category}/{sequence}/masks/frame{number:06d}.png"
    Image.fromarray(rgb).save(settings.out / image_path, quality=settings.jpeg_quality)
    Image.fromarray(mask, mode="L").save(settings.out / mask_path)
    r, t, k = (torch.from_numpy(np.asarray(c)) for c in cameras)
    viewpoint = co3d_viewpoint(r, t, k, (height, width))
    mass = float(mask.sum(dtype=np.float64) / 255.0) if mass is None else mass
    return frame_record(
        sequence, number, index / 30.0, image_path, (height, width), mask_path, mass, viewpoint,
        meta={"object": object_name, "synthetic": True},
    )  # fmt: skip


def camera_stats(r_obj: np.ndarray, t_obj: np.ndarray, k: np.ndarray, width: int, height: int) -> dict:
    """Elevations, distances (object radii) and field of view of a sequence's cameras, for the dataset card."""
    centres = -np.einsum("fji,fj->fi", r_obj, t_obj)  # object frame, radius-1 object
    distance = np.linalg.norm(centres, axis=1)
    return {
        "elevation_deg": np.degrees(np.arcsin(centres[:, 2] / distance)).tolist(),
        "distance_radii": distance.tolist(),
        "hfov_deg": float(np.degrees(2 * np.arctan(width / 2 / k[0, 0]))),
        "size": [width, height],
    }


def world_cameras(
    r_obj: np.ndarray, t_obj: np.ndarray, s: float, q: np.ndarray, o: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object-frame cameras X_cam = R X_obj + t re-expressed in the world X_w = s Q X_obj + o, camera units scaled
    by s too (projection is unchanged): (R_w = R Q^T, t_w = s t - R_w o, the 4 x 4 object-to-world)."""
    r_world = r_obj @ q.T
    t_world = s * t_obj - (r_world @ o[:, None])[..., 0]
    object_to_world = np.eye(4)
    object_to_world[:3, :3], object_to_world[:3, 3] = s * q, o
    return r_world, t_world, object_to_world


class SequenceWorker:
    """Renders jobs in one process, keeping the current object's mesh loaded (jobs come sorted by object)."""

    def __init__(self, settings: RenderSettings) -> None:
        self.settings = settings
        self.renderer = Renderer(samples=settings.msaa)
        self.mesh: Mesh | None = None

    def __call__(self, job: SequenceJob) -> dict:
        if self.mesh is None or self.mesh.name != job.entry.name:
            if self.mesh is not None:
                self.renderer.release(self.mesh.name)
            self.mesh = load_mesh(job.entry)
        return render_sequence(job, self.settings, self.renderer, self.mesh)
