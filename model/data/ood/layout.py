"""The scene of one OOD sequence, drawn once and rendered by both renderers (object frame: z up, radius 1, origin).

Two styles, as the issue's two failing sets: "photo", the lone object over a panned photo (capture.py's panning, a
wallpaper instead of training's photos), and "room", the object on the floor or a table inside a room, walls papered
with a wallpaper, a GIMP pattern or noise, floors and tables of GIMP's material patterns. Every surface carries
explicit uvs (box-mapped in world units), so that both renderers texture it alike. The light is scene.py's draw
(a key light from above, hemisphere fill); Mitsuba turns it into a lamp and a ceiling panel inside the room.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from model.data.capture import Background
from model.data.meshes import Mesh, MeshPart
from model.data.ood.images import keys, load_image, mirror_tile, noise_texture
from model.data.ood.texturing import box_uvs
from model.data.scene import sample_world_light
from model.data.scene_renderer import Placed, WorldLight
from model.data.textures import plain_texture

CEILING = (222, 220, 212)


@dataclass
class Layout:
    """What the renderers draw: placed meshes (the object first), the light, and a photo per frame ("photo")."""

    style: str
    placed: list[Placed]
    light: WorldLight
    near: float
    far: float
    backdrop: list[np.ndarray] | None = None
    room: dict | None = None  # radius, sides, floor_z, top, support_z: where Mitsuba's lamps go
    record: dict = field(default_factory=dict)


class PannedPhoto(Background):
    """capture.py's panned photo, of an OOD image."""

    def __init__(self, rng: np.random.Generator, width: int, height: int, key: str) -> None:
        photo = load_image(key).astype(np.float32) / 255.0
        if rng.uniform() < 0.5:
            photo = photo[:, ::-1]
        self.photo = np.clip(photo * rng.uniform(0.75, 1.15), 0, 1).astype(np.float32)
        self.width, self.height = width, height
        ph, pw = self.photo.shape[:2]
        self.crop = float(rng.uniform(0.55, 0.9)) * min(pw / width, ph / height)
        self.y0 = float(rng.uniform(0, ph - self.crop * height))


def _pick(rng: np.random.Generator, role: str) -> str:
    choices = keys(role)
    return choices[int(rng.integers(len(choices)))]


def _part(vertices, normals, uvs, faces, texture) -> MeshPart:
    return MeshPart(
        np.asarray(vertices, np.float32), np.asarray(normals, np.float32), np.asarray(uvs, np.float32),
        np.asarray(faces, np.uint32), texture,
    )  # fmt: skip


def box_mesh(name: str, lo, hi, texture: np.ndarray, repeats: float) -> Mesh:
    """An axis-aligned box, flat-shaded, box-mapped at `repeats` tiles per unit."""
    box = trimesh.creation.box(np.asarray(hi, float) - lo)
    box.apply_translation((np.asarray(hi, float) + lo) / 2)
    vertices = box.vertices[box.faces].reshape(-1, 3)
    normals = np.repeat(box.face_normals, 3, axis=0)
    faces = np.arange(len(vertices)).reshape(-1, 3)
    return Mesh(name, [_part(vertices, normals, box_uvs(vertices, faces, repeats), faces, texture)])


def walls_mesh(name: str, radius: float, z0: float, z1: float, sides: int, texture, repeats: tuple[float, float]):
    """The inward-facing walls of a `sides`-gon prism (u along the walls, v up, `repeats` tiles per unit)."""
    angles = np.linspace(0, 2 * np.pi, sides + 1) + np.pi / sides
    ring = radius * np.stack([np.cos(angles), np.sin(angles)], 1)
    side = float(np.linalg.norm(ring[1] - ring[0]))
    vertices, normals, uvs, faces = [], [], [], []
    for i in range(sides):
        a, b = ring[i], ring[i + 1]
        inward = -np.array([*(a + b) / 2, 0.0]) / np.linalg.norm((a + b) / 2)
        base = len(vertices)
        vertices += [[*a, z0], [*b, z0], [*b, z1], [*a, z1]]
        normals += [inward] * 4
        u0, u1 = i * side * repeats[0], (i + 1) * side * repeats[0]
        v1 = (z1 - z0) * repeats[1]
        uvs += [[u0, 0], [u1, 0], [u1, v1], [u0, v1]]
        faces += [[base, base + 2, base + 1], [base, base + 3, base + 2]]
    return Mesh(name, [_part(vertices, normals, uvs, faces, texture)])


def _wall_texture(rng: np.random.Generator, height: float) -> tuple[np.ndarray, tuple[float, float], str]:
    """(texture, (u, v) repeats per unit, key): a wallpaper (one copy the wall's height), a pattern, or noise."""
    kind = rng.choice(["wallpaper", "pattern", "noise"], p=[0.5, 0.3, 0.2])
    if kind == "noise":
        texture, key = noise_texture(rng)
        r = float(rng.uniform(0.04, 0.12))
        return texture, (r, r), key
    key = _pick(rng, "photo" if kind == "wallpaper" else "wall")
    if kind == "pattern" and not key.startswith("gimp-data:"):
        kind = "wallpaper"
    image = load_image(key)
    if kind == "pattern":
        r = float(rng.uniform(0.3, 0.8))
        return image, (r, r), key
    h, w = image.shape[:2]
    v = 1.0 / (2.0 * height)  # the mirrored tile holds two copies: one copy spans the wall's height
    return mirror_tile(image), (v * h / w, v), key


def _room(rng: np.random.Generator, name: str, obj: Mesh, centres: np.ndarray) -> tuple[list[Placed], dict, dict]:
    z_bottom = float(obj.vertices[:, 2].min())
    support_z = z_bottom + 0.003
    placed, record = [], {"support_z": support_z}
    if rng.uniform() < 0.5:
        sx, sy = rng.uniform(3.0, 7.0, size=2)
        offset = rng.uniform(-0.25, 0.25, size=2) * [sx, sy]
        lo_xy, hi_xy = offset - [sx / 2, sy / 2], offset + [sx / 2, sy / 2]
        thickness, height = rng.uniform(0.12, 0.35), rng.uniform(3.0, 6.0)
        key = _pick(rng, "floor")
        texture, repeats = load_image(key), float(rng.uniform(0.3, 0.9))
        placed.append(Placed(box_mesh(f"{name}/table", [*lo_xy, support_z - thickness], [*hi_xy, support_z], texture,
                                      repeats), np.eye(4)))  # fmt: skip
        leg = rng.uniform(0.15, 0.4)
        for k, (x, y) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
            corner = np.where([x, y], hi_xy - leg, lo_xy)
            lo = [*(corner + 0.1 * leg * np.array([1 - 2 * x, 1 - 2 * y])), support_z - height]
            hi = [lo[0] + leg, lo[1] + leg, support_z - thickness]
            placed.append(Placed(box_mesh(f"{name}/leg{k}", lo, hi, texture, repeats), np.eye(4)))
        floor_z = support_z - height
        record["table"] = {"texture": key, "size": [float(sx), float(sy)], "height": float(height)}
    else:
        floor_z = support_z
    reach = float(np.linalg.norm(centres[:, :2], axis=1).max())
    radius = reach * rng.uniform(1.5, 2.6) + 2.0
    top = float(centres[:, 2].max()) + radius * rng.uniform(0.6, 1.0)
    floor_key = _pick(rng, "floor")
    floor = box_mesh(f"{name}/floor", [-1.2 * radius, -1.2 * radius, floor_z - 0.5], [1.2 * radius, 1.2 * radius,
                     floor_z], load_image(floor_key), float(rng.uniform(0.15, 0.5)))  # fmt: skip
    sides = int(rng.choice([4, 4, 6, 48]))
    wall_texture, wall_repeats, wall_key = _wall_texture(rng, top - floor_z)
    walls = walls_mesh(f"{name}/walls", radius, floor_z, top, sides, wall_texture, wall_repeats)
    tint = float(rng.uniform(0.8, 1.1))
    ceiling = box_mesh(f"{name}/ceiling", [-1.2 * radius, -1.2 * radius, top], [1.2 * radius, 1.2 * radius, top + 0.5],
                       plain_texture(CEILING), 1.0)  # fmt: skip
    placed += [Placed(floor, np.eye(4)), Placed(walls, np.eye(4), tint=(tint,) * 3), Placed(ceiling, np.eye(4))]
    record.update({"floor": floor_key, "walls": wall_key, "sides": sides, "radius": radius, "floor_z": floor_z,
                   "top": top})  # fmt: skip
    room = {"radius": radius, "sides": sides, "floor_z": floor_z, "top": top, "support_z": support_z}
    return placed, record, room


def build_layout(
    rng: np.random.Generator, name: str, style: str, obj: Mesh, centres: np.ndarray, width: int, height: int
) -> Layout:
    """The scene around `obj` for cameras at `centres` (F, 3), in the object frame; draws from `rng` only."""
    light = sample_world_light(rng)
    placed = [Placed(obj, np.eye(4), is_object=True, casts_shadow=True)]
    reach = float(np.linalg.norm(centres, axis=1).max())
    if style == "photo":
        key = _pick(rng, "photo")
        pan = PannedPhoto(rng, width, height, key)
        frames = len(centres)
        backdrop = [(pan.frame(i / frames) * 255 + 0.5).astype(np.uint8) for i in range(frames)]
        return Layout(style, placed, light, 0.02, 4.0 * reach + 10, backdrop, None, {"style": style, "photo": key})
    if style != "room":
        raise ValueError(f"unknown style {style!r}")
    room_parts, record, room = _room(rng, name, obj, centres)
    far = 2.5 * room["radius"] + (room["top"] - room["floor_z"]) + 5
    return Layout(style, placed + room_parts, light, 0.02, far, None, room, {"style": style, **record})
