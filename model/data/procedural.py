"""Procedural objects: seeded random compositions of primitives, textured, whose symmetry is known by construction.

Object `index` of seed `seed` is always the same object, and no two indices share their random draws, so a
pool of any size never repeats a shape. An object is a body (box, cylinder, vase, cone, ellipsoid, a coaxial
stack of these, a prism on a random star polygon, a torus) plus, most of the time, off-axis details (handles,
bumps, spouts, fins, knobs) that make its pose visible. Its category is the kind of body; two kinds (prism,
torus) are held out of training, as CO3D's unseen categories.

Symmetry: a body alone is symmetric about its vertical axis (continuous for surfaces of revolution, k-fold
for boxes and regular prisms, spherical for a sphere); a stack keeps what its parts share (the gcd of their
orders); any off-axis detail or a photo printed on the body makes it "none". Plain colours, horizontal
stripes and fine material textures are counted as keeping the symmetry (a conservative label: the
symmetry-aware error then forgives what a texture might just have told apart).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.data.meshes import Mesh, MeshPart
from model.data.symmetry import Symmetry
from model.data.textures import load_texture, material_textures, plain_texture, scene_photos, stripes_texture

SEEN_CATEGORIES = ("proc_box", "proc_cylinder", "proc_vase", "proc_cone", "proc_ellipsoid", "proc_stack")
UNSEEN_CATEGORIES = ("proc_prism", "proc_torus")
CATEGORIES = SEEN_CATEGORIES + UNSEEN_CATEGORIES
_CATEGORY_STREAM, _SHAPE_STREAM = 0x5EED_0001, 0x5EED_0002
DETAIL_PROBABILITY = 0.65  # share of objects that get off-axis details (and so a visible pose)
CONTINUOUS = 0  # the "order" of a continuous symmetry in gcd arithmetic: gcd(0, k) = k


# Held-out kinds are drawn half as often as the others: enough test objects, most of the pool left to train.
_CATEGORY_WEIGHTS = np.array([1.0] * len(SEEN_CATEGORIES) + [0.5] * len(UNSEEN_CATEGORIES))


def procedural_category(seed: int, index: int) -> str:
    """The category of object `index`, drawn apart from its shape so that planning never builds a mesh."""
    rng = np.random.default_rng([seed, _CATEGORY_STREAM, index])
    return CATEGORIES[int(rng.choice(len(CATEGORIES), p=_CATEGORY_WEIGHTS / _CATEGORY_WEIGHTS.sum()))]


def procedural_name(index: int) -> str:
    return f"proc_{index:06d}"


@dataclass
class _Piece:
    """One primitive before texturing: its trimesh and its texture style."""

    mesh: object  # trimesh.Trimesh
    style: str  # "plain" | "stripes" | "material" | "photo"


def _revolve_profile(rng: np.random.Generator, height: float, radius: float, points: int):
    """A random vase-like profile (r, z) from the bottom to the top, revolved about z."""
    import trimesh

    z = np.linspace(0.0, height, points)
    r = radius * rng.uniform(0.35, 1.0, points)
    r[0] = radius * rng.uniform(0.6, 1.0)
    profile = np.concatenate([[[0.0, 0.0]], np.stack([r, z], 1), [[0.0, height]]])
    return trimesh.creation.revolve(profile, sections=40)


def _star_prism(rng: np.random.Generator, height: float, radius: float) -> tuple[object, int]:
    """A prism on a star-shaped polygon (fan-triangulated from its centre): (mesh, its order about z)."""
    import trimesh

    kind = rng.choice(["regular", "star", "blob"])
    n = int(rng.integers(3, 9))
    if kind == "regular":
        angles, radii, order = np.arange(n) * 2 * np.pi / n, np.full(n, radius), n
    elif kind == "star":
        angles = np.arange(2 * n) * np.pi / n
        radii = np.where(np.arange(2 * n) % 2 == 0, radius, radius * rng.uniform(0.4, 0.8))
        order = n
    else:
        m = int(rng.integers(5, 12))
        angles = np.sort(rng.uniform(0, 2 * np.pi, m))
        radii, order = radius * rng.uniform(0.45, 1.0, m), 1
    ring = np.stack([radii * np.cos(angles), radii * np.sin(angles)], 1)
    k = len(ring)
    bottom = np.concatenate([[[0, 0, 0]], np.c_[ring, np.zeros(k)]])
    top = bottom + [0, 0, height]
    vertices = np.concatenate([bottom, top])
    faces = []
    for i in range(k):
        a, b = 1 + i, 1 + (i + 1) % k
        faces += [[0, b, a], [k + 1, k + 1 + a, k + 1 + b], [a, b, k + 1 + b], [a, k + 1 + b, k + 1 + a]]
    return trimesh.Trimesh(vertices, np.asarray(faces), process=True), order


def _body(rng: np.random.Generator, category: str) -> tuple[list, int, bool]:
    """(trimeshes standing on z = 0, order of their common symmetry about z, spherical)."""
    import trimesh

    h, r = rng.uniform(0.5, 1.8), rng.uniform(0.25, 0.8)
    if category == "proc_box":
        a = r * 2
        b = a if rng.uniform() < 0.3 else a * rng.uniform(0.4, 0.85)
        box = trimesh.creation.box((a, b, h))
        box.apply_translation([0, 0, h / 2])
        return [box], (4 if a == b else 2), False
    if category == "proc_cylinder":
        cyl = trimesh.creation.cylinder(r, h, sections=40)
        cyl.apply_translation([0, 0, h / 2])
        return [cyl], CONTINUOUS, False
    if category == "proc_vase":
        return [_revolve_profile(rng, h, r, int(rng.integers(3, 7)))], CONTINUOUS, False
    if category == "proc_cone":
        top = r * rng.uniform(0.0, 0.6)
        profile = np.array([[0, 0], [r, 0], [top, h], [0, h]])
        return [trimesh.creation.revolve(profile, sections=40)], CONTINUOUS, False
    if category == "proc_ellipsoid":
        sphere = trimesh.creation.icosphere(3)
        kind = rng.choice(["sphere", "round", "oval"], p=[0.2, 0.4, 0.4])
        radii = {"sphere": (r, r, r), "round": (r, r, h / 2), "oval": (r, r * rng.uniform(0.45, 0.8), h / 2)}[kind]
        sphere.apply_scale(radii)
        sphere.apply_translation([0, 0, radii[2]])
        order = {"sphere": CONTINUOUS, "round": CONTINUOUS, "oval": 2}[kind]
        return [sphere], order, kind == "sphere"
    if category == "proc_prism":
        prism, order = _star_prism(rng, h, r)
        return [prism], order, False
    if category == "proc_torus":
        minor = r * rng.uniform(0.15, 0.45)
        torus = trimesh.creation.torus(r, minor, major_sections=40, minor_sections=16)
        torus.apply_translation([0, 0, minor])
        return [torus], CONTINUOUS, False
    if category == "proc_stack":
        parts, order, z = [], CONTINUOUS, 0.0
        for _ in range(int(rng.integers(2, 4))):
            sub = str(rng.choice(["proc_box", "proc_cylinder", "proc_vase", "proc_cone", "proc_ellipsoid"]))
            pieces, sub_order, _ = _body(rng, sub)
            scale = rng.uniform(0.45, 1.0)
            for p in pieces:
                p.apply_scale(scale)
                p.apply_translation([0, 0, z])
            z = max(p.bounds[1, 2] for p in pieces) - 0.02
            parts += pieces
            order = math.gcd(order, sub_order)
        return parts, order, False
    raise ValueError(f"unknown procedural category {category!r}")


def _surface_point(vertices: np.ndarray, azimuth: float, z: float) -> np.ndarray:
    """Roughly where the ray from the axis at height z, towards `azimuth`, leaves the body."""
    direction = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    band = vertices[np.abs(vertices[:, 2] - z) < 0.15 * (np.ptp(vertices[:, 2]) + 1e-6)]
    band = band if len(band) else vertices
    reach = max(float((band @ direction).max()), 0.05)
    return direction * reach + [0, 0, z]


def _details(rng: np.random.Generator, body: list) -> list:
    """1-3 off-axis parts attached to the body's side or top."""
    import trimesh

    vertices = np.concatenate([p.vertices for p in body])
    z_min, z_max = vertices[:, 2].min(), vertices[:, 2].max()
    size = max(z_max - z_min, np.abs(vertices[:, :2]).max())
    out = []
    for _ in range(int(rng.integers(1, 4))):
        kind = rng.choice(["handle", "bump", "spout", "fin", "knob"])
        azimuth = rng.uniform(0, 2 * np.pi)
        z = rng.uniform(z_min + 0.25 * (z_max - z_min), z_max - 0.15 * (z_max - z_min))
        anchor = _surface_point(vertices, azimuth, z)
        turn = trimesh.transformations.rotation_matrix(azimuth, [0, 0, 1])
        if kind == "handle":  # a ring in the vertical plane through the axis, half inside the body
            major = rng.uniform(0.12, 0.3) * size
            part = trimesh.creation.torus(major, major * rng.uniform(0.15, 0.3), major_sections=24, minor_sections=10)
            part.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
            part.apply_scale([1.0, 1.0, rng.uniform(1.0, 1.6)])
            part.apply_transform(turn)
            part.apply_translation(anchor)
        elif kind == "bump":
            part = trimesh.creation.icosphere(2, radius=rng.uniform(0.06, 0.16) * size)
            part.apply_translation(anchor)
        elif kind == "spout":  # a cone pointing outwards and up
            length = rng.uniform(0.15, 0.4) * size
            part = trimesh.creation.cone(rng.uniform(0.05, 0.12) * size, length, sections=20)
            tilt = trimesh.transformations.rotation_matrix(np.pi / 2 - rng.uniform(0.2, 0.9), [0, 1, 0])
            part.apply_transform(turn @ tilt)
            part.apply_translation(anchor - 0.3 * length * (anchor - [0, 0, z]) / (np.linalg.norm(anchor[:2]) + 1e-6))
        elif kind == "fin":  # a thin radial plate
            extent = rng.uniform(0.15, 0.35) * size
            part = trimesh.creation.box((extent, rng.uniform(0.02, 0.06) * size, rng.uniform(0.2, 0.5) * size))
            part.apply_transform(turn)
            part.apply_translation(anchor + 0.35 * extent * np.array([np.cos(azimuth), np.sin(azimuth), 0]))
        else:  # a knob on top, away from the axis
            top = _surface_point(vertices, azimuth, z_max - 0.05 * (z_max - z_min)) * [0.6, 0.6, 1.0]
            radius = rng.uniform(0.04, 0.1) * size
            part = trimesh.creation.cylinder(radius, rng.uniform(0.06, 0.2) * size, sections=16)
            part.apply_translation(top + [0, 0, part.bounds[1, 2]])
        out.append(part)
    return out


def _texture(rng: np.random.Generator, style: str, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, str]:
    """(texture, uvs, triplanar repeats per unit, shared key or "") of one piece in a texture style."""
    uvs = np.zeros((len(vertices), 2), dtype=np.float32)
    if style == "plain":
        return plain_texture(rng.integers(25, 235, size=3)), uvs, 0.0, ""
    if style == "stripes":
        height = max(float(np.ptp(vertices[:, 2])), 1e-6)
        uvs[:, 0], uvs[:, 1] = 0.5, (vertices[:, 2] - vertices[:, 2].min()) / height
        return stripes_texture(rng, int(rng.integers(2, 7))), uvs, 0.0, ""
    files = material_textures() if style == "material" else scene_photos()
    path = files[int(rng.integers(len(files)))]
    repeats = rng.uniform(0.6, 2.0) if style == "material" else rng.uniform(0.35, 0.8)
    return load_texture(path), uvs, float(repeats), str(path)


def procedural_object(seed: int, index: int) -> tuple[Mesh, Symmetry, str]:
    """(mesh in the normalised object frame of model/data/meshes.py, its symmetry, its category)."""
    import trimesh

    category = procedural_category(seed, index)
    rng = np.random.default_rng([seed, _SHAPE_STREAM, index])
    body, order, spherical = _body(rng, category)
    body_style = str(rng.choice(["plain", "stripes", "material", "photo"], p=[0.35, 0.15, 0.3, 0.2]))
    pieces = [_Piece(b, body_style) for b in body]
    detailed = rng.uniform() < DETAIL_PROBABILITY
    if detailed:
        pieces += [_Piece(d, str(rng.choice(["plain", "material"]))) for d in _details(rng, body)]
    if detailed or body_style == "photo" or order == 1:
        symmetry = Symmetry("none")
    elif spherical and body_style == "plain":
        symmetry = Symmetry("spherical")
    elif order == CONTINUOUS or (spherical and body_style != "plain"):
        symmetry = Symmetry("continuous")
    else:
        symmetry = Symmetry("k-fold", order=order)
    everything = np.concatenate([p.mesh.vertices for p in pieces])
    centre = (everything.min(0) + everything.max(0)) / 2
    radius = float(np.linalg.norm(everything - centre, axis=1).max())
    parts = []
    for piece in pieces:
        shaded = trimesh.graph.smooth_shade(piece.mesh, angle=np.radians(35))
        vertices = ((np.asarray(shaded.vertices) - centre) / radius).astype(np.float32)
        normals = np.asarray(shaded.vertex_normals, dtype=np.float32)
        texture, uvs, triplanar, key = _texture(rng, piece.style, vertices)
        faces = np.asarray(shaded.faces, dtype=np.uint32)
        parts.append(MeshPart(vertices, normals, uvs, faces, texture, triplanar, key or None))
    return Mesh(f"{procedural_name(index)}@{seed}", parts), symmetry, category
