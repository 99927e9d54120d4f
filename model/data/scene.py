"""The scene a sequence is captured in, laid out around the object (object frame: z up, radius 1, at the origin).

Most sequences ("room") put the object on a support (a table top on legs, or the floor itself) textured with a
material, inside a surround (a box room or a cylinder, `sides` walls) papered with a real photo or a material,
with a few procedural props on the floor beyond the cameras' path (so they never hide the object), all lit by a
light fixed in the room. The camera renders all of it, so the background moves as in a walk-around capture.
A minority keeps the lone object over a photo ("photo", renderer v1's panned backdrop) or a flat colour
("flat"), for robustness. Every draw comes from the sequence's generator; props come from a fixed bank.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np

from model.data.meshes import Mesh, MeshPart
from model.data.scene_renderer import Placed, WorldLight
from model.data.textures import load_texture, material_textures, plain_texture, scene_photos

STYLES = ("room", "photo", "flat")
PROP_SEED = 0x9409  # the prop bank is one fixed set of procedural objects, whatever the render's seed
# Plain colours of each role when SceneConfig.probe_colours is set (tests find the parts in the photos by colour;
# that mode has no props).
PROBE_COLOURS = {"support": (230, 30, 30), "floor": (30, 30, 230), "surround": (30, 230, 30)}


@dataclass(frozen=True)
class SceneConfig:
    """Ranges of the scene's random draws, with the reason for each."""

    style_shares: tuple[float, float, float] = (0.85, 0.1, 0.05)  # room, photo composite, flat colour
    table_probability: float = 0.5  # else the object stands on the floor
    table_size: tuple[float, float] = (3.0, 7.0)  # table top side, in object radii (a mug on a kitchen table)
    table_height: tuple[float, float] = (3.0, 6.0)
    props: tuple[int, int] = (2, 5)
    prop_size: tuple[float, float] = (0.8, 3.0)  # radii of the props, in object radii
    surround_margin: tuple[float, float] = (1.5, 2.6)  # surround radius over the farthest camera's reach
    sides: tuple[int, ...] = (4, 4, 6, 48, 48)  # 4: a box room, 48: a round backdrop
    photo_walls: float = 0.6  # share of surrounds papered with a photo (else a material)
    probe_colours: bool = False  # tests only: unlit plain colours per role (PROBE_COLOURS)


@dataclass
class Layout:
    """What `build_scene` gives the renderer, and its description for render.json."""

    style: str
    placed: list[Placed]
    light: WorldLight
    near: float
    far: float
    shadow_centre: np.ndarray
    shadow_half: float
    record: dict = field(default_factory=dict)


def _part(vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, texture: np.ndarray, **kw) -> MeshPart:
    uvs = kw.pop("uvs", np.zeros((len(vertices), 2)))
    return MeshPart(
        vertices.astype(np.float32), normals.astype(np.float32), uvs.astype(np.float32), faces.astype(np.uint32),
        texture, **kw,
    )  # fmt: skip


def _box(name: str, lo: np.ndarray, hi: np.ndarray, texture: np.ndarray, repeats: float, key: str | None) -> Mesh:
    """An axis-aligned box with flat normals, textured triplanar in world units."""
    import trimesh

    box = trimesh.creation.box(np.asarray(hi) - lo)
    box.apply_translation((np.asarray(hi) + lo) / 2)
    flat = trimesh.graph.smooth_shade(box, angle=np.radians(10))
    return Mesh(
        name, [_part(flat.vertices, flat.vertex_normals, flat.faces, texture, triplanar=repeats, texture_key=key)]
    )


def _surround(name: str, radius: float, z0: float, z1: float, sides: int, texture, key, tiles: int, photo: bool):
    """Walls of a `sides`-gon prism facing inwards (u around, v up), and a ceiling."""
    angles = np.linspace(0, 2 * np.pi, sides + 1) + np.pi / sides
    ring = radius * np.stack([np.cos(angles), np.sin(angles)], 1)
    vertices, normals, uvs, faces = [], [], [], []
    for i in range(sides):
        a, b = ring[i], ring[i + 1]
        inward = -np.array([*(a + b) / 2, 0.0]) / np.linalg.norm((a + b) / 2)
        base = len(vertices)
        vertices += [[*a, z0], [*b, z0], [*b, z1], [*a, z1]]
        normals += [inward] * 4
        u0, u1 = tiles * i / sides, tiles * (i + 1) / sides
        uvs += [[u0, 0], [u1, 0], [u1, 1], [u0, 1]]
        faces += [[base, base + 2, base + 1], [base, base + 3, base + 2]]
    walls = _part(
        np.array(vertices), np.array(normals), np.array(faces), texture, uvs=np.array(uvs),
        triplanar=0.0 if photo else 0.25, texture_key=key,
    )  # fmt: skip
    ceiling_v = np.array([[0, 0, z1]] + [[*p, z1] for p in ring[:-1]])
    ceiling_f = np.array([[0, 1 + (i + 1) % sides, 1 + i] for i in range(sides)])
    ceiling = _part(ceiling_v, np.tile([0, 0, -1.0], (len(ceiling_v), 1)), ceiling_f, plain_texture((200, 198, 192)))
    return Mesh(name, [walls]), Mesh(name + "/ceiling", [ceiling])


class PropBank:
    """A fixed set of procedural objects used as props, built on first use (the same in every worker)."""

    SIZE = 48

    def __init__(self) -> None:
        self._props: dict[int, Mesh] = {}

    def get(self, index: int) -> Mesh:
        from model.data.procedural import procedural_object

        if index not in self._props:
            mesh, _, _ = procedural_object(PROP_SEED, index)
            mesh.name = f"prop/{index}"
            self._props[index] = mesh
        return self._props[index]


def _material(rng: np.random.Generator, probe: str | None, config: SceneConfig) -> tuple[np.ndarray, str | None]:
    if config.probe_colours and probe is not None:
        return plain_texture(PROBE_COLOURS[probe]), None
    files = material_textures()
    path = files[int(rng.integers(len(files)))]
    return load_texture(path), str(path)


def _translation(offset, scale: float = 1.0) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] *= scale
    m[:3, 3] = offset
    return m


def sample_world_light(rng: np.random.Generator) -> WorldLight:
    """A key light from above (a window or a lamp) of random colour and strength, and a soft hemisphere fill."""
    azimuth, elevation = rng.uniform(0, 2 * np.pi), rng.uniform(np.radians(35), np.radians(75))
    direction = (np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation))
    warmth = rng.uniform(-0.12, 0.12)
    key = rng.uniform(0.45, 0.8)
    fill = rng.uniform(0.3, 0.5)
    return WorldLight(
        direction=tuple(float(v) for v in direction),  # type: ignore[arg-type]
        colour=tuple(float(key * (1 + s * warmth)) for s in (1.0, 0.0, -1.0)),  # type: ignore[arg-type]
        sky=tuple(float(fill * (1 + s * 0.05)) for s in (-1.0, 0.0, 1.0)),  # type: ignore[arg-type]
        ground=tuple(float(fill * 0.6 * (1 + s * 0.08)) for s in (1.0, 0.0, -1.0)),  # type: ignore[arg-type]
        specular=float(rng.uniform(0.0, 0.3)),
        shininess=float(rng.uniform(8, 64)),
        exposure=float(rng.uniform(0.85, 1.15)),
    )


def sample_style(rng: np.random.Generator, config: SceneConfig) -> str:
    shares = np.asarray(config.style_shares, dtype=np.float64)
    return STYLES[int(rng.choice(len(STYLES), p=shares / shares.sum()))]


def build_scene(
    rng: np.random.Generator,
    name: str,
    obj: Mesh,
    centres: np.ndarray,
    style: str,
    config: SceneConfig,
    props: PropBank,
) -> Layout:
    """The scene around `obj` (identity placement) for cameras at `centres` (F, 3), object frame."""
    light = sample_world_light(rng)
    obj_placed = Placed(obj, np.eye(4), is_object=True, casts_shadow=True)
    reach = float(np.linalg.norm(centres[:, :2], axis=1).max())
    z_bottom = float(obj.vertices[:, 2].min())
    support_z = z_bottom + 0.003  # sunk a hair into its support: never floating
    if style != "room":
        near, far = 0.02, 4.0 * reach + 10
        return Layout(style, [obj_placed], light, near, far, np.zeros(3), 4.0, {"style": style})
    probe = config.probe_colours
    placed = [obj_placed]
    record: dict = {"style": style, "support_z": support_z}
    if rng.uniform() < config.table_probability:
        sx, sy = rng.uniform(*config.table_size, size=2)
        offset = rng.uniform(-0.25, 0.25, size=2) * [sx, sy]
        lo_xy, hi_xy = offset - [sx / 2, sy / 2], offset + [sx / 2, sy / 2]
        thickness, height = rng.uniform(0.12, 0.35), rng.uniform(*config.table_height)
        texture, key = _material(rng, "support", config)
        repeats = rng.uniform(0.1, 0.4)
        top = _box(f"{name}/table", [*lo_xy, support_z - thickness], [*hi_xy, support_z], texture, repeats, key)
        placed.append(Placed(top, np.eye(4), unlit=probe))
        leg = rng.uniform(0.15, 0.4)
        for k, (x, y) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
            corner = np.where([x, y], hi_xy - leg, lo_xy)
            lo = [*(corner + 0.1 * leg * np.array([1 - 2 * x, 1 - 2 * y])), support_z - height]
            hi = [lo[0] + leg, lo[1] + leg, support_z - thickness]
            placed.append(Placed(_box(f"{name}/leg{k}", lo, hi, texture, repeats, key), np.eye(4), unlit=probe))
        floor_z = support_z - height
        record["table"] = {"min": [*lo_xy.tolist(), support_z - thickness], "max": [*hi_xy.tolist(), support_z]}
    else:
        floor_z = support_z
    radius = reach * rng.uniform(*config.surround_margin) + 2.0
    cam_top = float(centres[:, 2].max())
    top = cam_top + radius * rng.uniform(0.6, 1.0)
    floor_texture, floor_key = _material(rng, "floor", config)
    floor = _box(
        f"{name}/floor", [-1.2 * radius, -1.2 * radius, floor_z - 0.5], [1.2 * radius, 1.2 * radius, floor_z],
        floor_texture, rng.uniform(0.08, 0.3), floor_key,
    )  # fmt: skip
    placed.append(Placed(floor, np.eye(4), unlit=probe))
    sides = int(rng.choice(config.sides))
    photo = rng.uniform() < config.photo_walls and not probe
    if photo:
        files = scene_photos()
        path = files[int(rng.integers(len(files)))]
        wall_texture, wall_key = load_texture(path), str(path)
        h, w = wall_texture.shape[:2]
        # Even tile counts close the mirrored wallpaper without a seam; the photo keeps roughly its aspect.
        tiles = max(2, 2 * round(2 * np.pi * radius / ((top - floor_z) * w / h) / 2))
    else:
        wall_texture, wall_key = _material(rng, "surround", config)
        tiles = 1
    walls, ceiling = _surround(f"{name}/surround", radius, floor_z, top, sides, wall_texture, wall_key, tiles, photo)
    brightness = 1.0 if probe else float(rng.uniform(0.75, 1.1))
    placed.append(Placed(walls, np.eye(4), unlit=photo or probe, mirror_u=photo, tint=(brightness,) * 3))
    placed.append(Placed(ceiling, np.eye(4), unlit=probe))
    record["surround"] = {"radius": radius, "sides": sides, "z": [floor_z, top], "photo": photo}
    record["floor_z"] = floor_z
    record["props"] = []
    for _ in range(0 if probe else int(rng.integers(config.props[0], config.props[1] + 1))):
        index = int(rng.integers(PropBank.SIZE))
        prop = props.get(index)
        size = rng.uniform(*config.prop_size)
        distance = rng.uniform(reach + size + 0.5, max(reach + size + 0.6, radius - size - 0.2))
        azimuth = rng.uniform(0, 2 * np.pi)
        lift = -float(prop.vertices[:, 2].min()) * size
        at = [distance * np.cos(azimuth), distance * np.sin(azimuth), floor_z + lift]
        placed.append(Placed(prop, _translation(at, size), unlit=probe))
        record["props"].append({"index": index, "at": at, "scale": size})
    near, far = 0.02, 2.5 * radius + (top - floor_z) + 5
    return Layout(style, placed, light, near, far, np.array([0.0, 0.0, support_z]), 4.0, record)


def sequence_seed(seed: int, name: str) -> list[int]:
    """The generator key of one sequence: its name and the render's seed, not the worker or the order."""
    return [seed, zlib.crc32(name.encode())]
