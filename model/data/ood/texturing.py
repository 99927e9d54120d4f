"""Textures for the held-out YCB shapes (untextured STL scans) and explicit uvs for parts the training renderer maps
triplanar (Mitsuba needs uvs).

A YCB shape draws one style: a plain colour, horizontal stripes (both keep a shape's symmetry about its vertical
axis), an OpenSimplex noise field or a GIMP pattern, both box-mapped (each face takes the two coordinates across its
dominant normal axis) at a scale where their features show in a 224 px frame: these make a round shape's pose
visible, and labels.py's rule sees that.
"""

from __future__ import annotations

import numpy as np

from model.data.meshes import Mesh, MeshPart
from model.data.ood.images import keys, load_image, noise_texture
from model.data.textures import plain_texture, stripes_texture

STYLES = ("plain", "stripes", "noise", "pattern")
STYLE_SHARES = (0.2, 0.15, 0.35, 0.3)


def unweld(part: MeshPart) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (3F, 3), normals (3F, 3), faces (F, 3)): every face its own three corners, the normals kept."""
    corners = part.faces.reshape(-1)
    return part.vertices[corners], part.normals[corners], np.arange(len(corners), dtype=np.uint32).reshape(-1, 3)


def box_uvs(vertices: np.ndarray, faces: np.ndarray, repeats: float, offset=(0.0, 0.0)) -> np.ndarray:
    """Per-corner uvs (V, 2) of an unwelded mesh: each face projected along its dominant normal axis, `repeats`
    texture tiles per unit length, shifted by `offset` tiles (the training renderer's triplanar mapping, without its
    blending)."""
    tri = vertices[faces]  # (F, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(normal), axis=1)  # (F,)
    across = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # the two other axes, as the shader's p.yz / p.xz / p.xy
    uv = np.take_along_axis(tri, np.repeat(across[:, None, :], 3, axis=1), axis=2)  # (F, 3, 2)
    out = np.zeros((len(vertices), 2), np.float32)
    out[faces.reshape(-1)] = (uv * repeats + np.asarray(offset)).reshape(-1, 2)
    return out


def mapped_part(part: MeshPart, texture: np.ndarray, repeats: float, key: str | None, offset=(0.0, 0.0)) -> MeshPart:
    """The part unwelded and box-mapped with `texture`."""
    vertices, normals, faces = unweld(part)
    return MeshPart(vertices, normals, box_uvs(vertices, faces, repeats, offset), faces, texture, 0.0, key)


def _offset(rng: np.random.Generator) -> tuple[float, float]:
    """A uv shift away from the mirror lines of images.mirror_tile (0 and 0.5 tiles): centred on one, a texture
    would be symmetric under a half turn."""
    return float(rng.uniform(0.1, 0.4)), float(rng.uniform(0.1, 0.4))


def texture_ycb(mesh: Mesh, rng: np.random.Generator) -> tuple[Mesh, str]:
    """(the mesh textured in one drawn style, the style)."""
    style = STYLES[int(rng.choice(len(STYLES), p=STYLE_SHARES))]
    parts = []
    for part in mesh.parts:
        if style == "plain":
            colour = plain_texture(rng.integers(25, 235, 3))
            parts.append(MeshPart(part.vertices, part.normals, part.uvs, part.faces, colour))
        elif style == "stripes":
            z = part.vertices[:, 2]
            uvs = np.stack([np.full_like(z, 0.5), (z - z.min()) / max(float(np.ptp(z)), 1e-6)], axis=1)
            texture = stripes_texture(rng, int(rng.integers(2, 7)))
            parts.append(MeshPart(part.vertices, part.normals, uvs.astype(np.float32), part.faces, texture))
        elif style == "noise":
            texture, key = noise_texture(rng)
            parts.append(mapped_part(part, texture, float(rng.uniform(0.25, 0.6)), key, _offset(rng)))
        else:
            choices = keys("print")
            key = choices[int(rng.integers(len(choices)))]
            parts.append(mapped_part(part, load_image(key), float(rng.uniform(0.3, 0.7)), key, _offset(rng)))
    return Mesh(mesh.name, parts), style


def with_uvs(part: MeshPart) -> MeshPart:
    """A part the training renderer maps triplanar, box-mapped into explicit uvs (for Mitsuba); others unchanged."""
    if part.triplanar <= 0:
        return part
    return mapped_part(part, part.texture, part.triplanar, part.texture_key)
