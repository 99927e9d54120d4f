"""Symmetry labels of meshes no one declared (the held-out objects), by a rule that can be checked by hand.

The project labels its catalogue by hand (model/data/meshes.py DECLARED_SYMMETRY) and its procedural objects by
construction; the OOD set keeps those labels for its training objects. For the held-out objects, the label is read
off the coloured surface, with the project's conventions (model/data/symmetry.py: rotations about the vertical axis
through the centre only, as objects stand on a support):

- sample points on the surface with their texture colours, and a second, independent sample (the noise floor);
- a rotation R is a symmetry when the second sample moved by R lies as close to the first sample's surface as the
  unmoved second sample does (mean and 99th percentile distance, within TOLERANCE and TAIL_TOLERANCE), and its
  colours match those of the nearest points there as well (within TOLERANCE and COLOUR_SLACK);
- "continuous" when every one of TEST_ANGLES about z is a symmetry ("spherical" when rotations about x and y are
  too); else "k-fold" of the largest k in 2..MAX_ORDER whose 360/k is one; else "none".
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from model.data.meshes import Mesh
from model.data.ood.texturing import with_uvs
from model.data.symmetry import Symmetry

SAMPLES = 6000
TOLERANCE = 1.3  # a symmetry's mean distance (and colour difference) within this factor of the noise floor's
TAIL_TOLERANCE = 1.5  # and its 99th percentile distance (a small handle moves few points, far)
COLOUR_SLACK = 0.01  # plus this much colour difference (summed over 3 channels in [0, 1]): texel noise
TEST_ANGLES = (23.0, 71.0, 137.0, 199.0, 290.0)
MAX_ORDER = 8


def _rotation(axis: str, degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def _texel(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest texels (N, 3) in [0, 1] at OBJ-convention uvs (v up, repeating), as the renderers sample them."""
    h, w = texture.shape[:2]
    col = np.floor((uv[:, 0] % 1.0) * w).astype(int) % w
    row = np.floor((1.0 - uv[:, 1] % 1.0) * h).astype(int) % h
    return texture[row, col].astype(np.float64) / 255.0


def coloured_samples(mesh: Mesh, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 6): surface points (area-weighted over every part) and their colours in [0, 1]."""
    parts = [with_uvs(part) for part in mesh.parts]  # triplanar parts box-mapped, as Mitsuba draws them
    triangles, uvs, owners = [], [], []
    for index, part in enumerate(parts):
        triangles.append(part.vertices[part.faces].astype(np.float64))
        uvs.append(part.uvs[part.faces].astype(np.float64))
        owners.append(np.full(len(part.faces), index))
    tri, uv, owner = np.concatenate(triangles), np.concatenate(uvs), np.concatenate(owners)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    face = rng.choice(len(tri), size=count, p=area / area.sum())
    a, b = rng.uniform(size=(2, count))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    weights = np.stack([1 - a - b, a, b], axis=1)[:, :, None]
    points = (tri[face] * weights).sum(1)
    coords = (uv[face] * weights).sum(1)
    colours = np.zeros((count, 3))
    for index, part in enumerate(parts):
        mine = owner[face] == index
        colours[mine] = _texel(part.texture, coords[mine])
    return np.concatenate([points, colours], axis=1)


def _errors(
    tree: cKDTree, reference: np.ndarray, probe: np.ndarray, rotation: np.ndarray
) -> tuple[float, float, float]:
    """(mean, 99th percentile) of the moved probe points' distances to the reference surface, and the mean colour
    difference between each moved point and its nearest reference point."""
    distance, nearest = tree.query(probe[:, :3] @ rotation.T)
    colour = np.abs(probe[:, 3:] - reference[nearest, 3:]).sum(1)
    return float(distance.mean()), float(np.percentile(distance, 99)), float(colour.mean())


def label_symmetry(mesh: Mesh, seed: int = 0) -> Symmetry:
    """The mesh's symmetry by the module's rule."""
    rng = np.random.default_rng(seed)
    reference, probe = coloured_samples(mesh, SAMPLES, rng), coloured_samples(mesh, SAMPLES, rng)
    tree = cKDTree(reference[:, :3])
    floor = _errors(tree, reference, probe, np.eye(3))

    def symmetric(axis: str, degrees: float) -> bool:
        moved = _errors(tree, reference, probe, _rotation(axis, degrees))
        return (
            moved[0] <= TOLERANCE * floor[0]
            and moved[1] <= TAIL_TOLERANCE * floor[1]
            and moved[2] <= TOLERANCE * floor[2] + COLOUR_SLACK
        )

    if all(symmetric("z", a) for a in TEST_ANGLES):
        if symmetric("x", 57.0) and symmetric("y", 113.0):
            return Symmetry("spherical")
        return Symmetry("continuous")
    for order in range(MAX_ORDER, 1, -1):
        if symmetric("z", 360.0 / order):
            return Symmetry("k-fold", order=order)
    return Symmetry("none")
