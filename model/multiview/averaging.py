"""Rotation averaging: one rotation per frame, consistent with the relative rotations of many pairs.

Conventions as in model/two_view: frame i's rotation R_i maps the first frame's camera coordinates to frame i's
(X_i = R_i X_0 + t_i, so R_0 = I), and a pair (i, j) measures R_ij = R_j R_i^T.

The method (Chatterjee and Govindu, "Robust relative rotation averaging", TPAMI 2018, in its plainest form):
- a start from the maximum spanning tree of the pairs weighted by their inliers (the chain of the best-supported
  pairs from frame 0), so one wrong pair cannot poison the start unless it is a bridge;
- iteratively reweighted least squares in the tangent space: each pair's residual log(R_ij (R_j R_i^T)^T) is
  linear in the frames' updates (X_j = exp(x_j) R_j: residual ~ x_j - R_j R_i^T x_i), solved for all frames at
  once, weighted by the pair's inliers times a Cauchy weight of its residual angle, so wrong pairs (repeated
  texture, a symmetric object's mirror view) lose their say.

numpy only: a 3F x 3F normal-equation solve (F frames, 600 x 600 for 200 frames) takes milliseconds.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.linalg import spsolve

from model.multiview.so3 import angle_deg, exp_map, log_map

CAUCHY_SCALE_DEG = 5.0  # residual angle where a pair's robust weight halves
ITERATIONS = 20
STEP_TOLERANCE = 1e-7  # radians: a step this small ends the iterations
INLIER_RESIDUAL_DEG = 10.0  # a pair whose residual under the solution is within this backs it
TRIANGLE_TOLERANCE_DEG = 5.0  # a loop of three right pairs closes within a few degrees of noise


@dataclass(frozen=True)
class PairRotation:
    """What one pair says: frames (i, j), R_ij (X_j = R_ij X_i) and its weight (the inliers supporting it)."""

    i: int
    j: int
    rotation: np.ndarray
    weight: float


@dataclass(frozen=True)
class Averaged:
    """rotations (F, 3, 3): each frame's R_i (the identity where not reached); reached (F,) bool: frame i is
    connected to frame 0 by the pairs; residual_deg (P,): each pair's residual angle under the solution."""

    rotations: np.ndarray
    reached: np.ndarray
    residual_deg: np.ndarray


def triangle_votes(pairs: list[PairRotation], tolerance_deg: float = TRIANGLE_TOLERANCE_DEG) -> np.ndarray:
    """(P,) for each pair, the triangles (i, j, k) of pairs that close within `tolerance_deg` minus those that do
    not: a wrong pair breaks every loop it is part of, a right one closes those of other right pairs."""
    lookup = {}
    for p in pairs:
        lookup[(p.i, p.j)] = p.rotation
        lookup[(p.j, p.i)] = p.rotation.T
    neighbours: dict[int, set[int]] = {}
    for p in pairs:
        neighbours.setdefault(p.i, set()).add(p.j)
        neighbours.setdefault(p.j, set()).add(p.i)
    which, first, second = [], [], []  # each triangle: the pair, R_im, R_mj
    for k, p in enumerate(pairs):
        for m in neighbours[p.i] & neighbours[p.j]:
            which.append(k)
            first.append(lookup[(p.i, m)])
            second.append(lookup[(m, p.j)])
    votes = np.zeros(len(pairs))
    if which:
        measured = np.stack([pairs[k].rotation for k in which])
        closes = angle_deg(np.stack(second) @ np.stack(first), measured) < tolerance_deg
        np.add.at(votes, np.array(which), np.where(closes, 1.0, -1.0))
    return votes


def spanning_tree(frames: int, pairs: list[PairRotation], root: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(rotations (F, 3, 3), reached (F,)): the chain of rotations along the maximum spanning tree (Prim's) from
    `root`, the pairs taken by their triangle votes first (loops they close), then by their weight."""
    rotations = np.tile(np.eye(3), (frames, 1, 1))
    reached = np.zeros(frames, dtype=bool)
    reached[root] = True
    votes = triangle_votes(pairs)
    touching: dict[int, list[int]] = {}
    for k, p in enumerate(pairs):
        touching.setdefault(p.i, []).append(k)
        touching.setdefault(p.j, []).append(k)
    heap = [(-votes[k], -pairs[k].weight, k) for k in touching.get(root, [])]
    heapq.heapify(heap)
    while heap:
        k = heapq.heappop(heap)[2]
        p = pairs[k]
        if reached[p.i] and reached[p.j]:
            continue
        if reached[p.i]:
            new, rotations[p.j] = p.j, p.rotation @ rotations[p.i]
        else:
            new, rotations[p.i] = p.i, p.rotation.T @ rotations[p.j]
        reached[new] = True
        for q in touching[new]:
            if not (reached[pairs[q].i] and reached[pairs[q].j]):
                heapq.heappush(heap, (-votes[q], -pairs[q].weight, q))
    return rotations, reached


def residual_angles(rotations: np.ndarray, pairs: list[PairRotation]) -> np.ndarray:
    """(P,) degrees: the angle between each pair's R_ij and the one the frames' rotations imply."""
    if not pairs:
        return np.zeros(0)
    measured = np.stack([p.rotation for p in pairs])
    implied = np.stack([rotations[p.j] @ rotations[p.i].T for p in pairs])
    return np.degrees(np.linalg.norm(log_map(measured @ implied.transpose(0, 2, 1)), axis=-1))


def average_rotations(
    frames: int,
    pairs: list[PairRotation],
    initial: np.ndarray | None = None,
    iterations: int = ITERATIONS,
    cauchy_deg: float = CAUCHY_SCALE_DEG,
    root: int = 0,
) -> Averaged:
    """Robust averaging of `pairs` over `frames` frames, frame `root` fixed. `initial` (F, 3, 3) starts the
    iterations where a previous solve ended (a session adding one frame); frames it leaves unreached, or all
    without it, start from the spanning tree."""
    tree, reached = spanning_tree(frames, pairs, root)
    rotations = tree if initial is None else np.where(_known(initial)[:, None, None], initial, tree)
    rotations[root] = np.eye(3)
    used = [p for p in pairs if reached[p.i] and reached[p.j]]
    index = -np.ones(frames, dtype=np.int64)  # frame -> its unknown's slot (root and unreached: none)
    free = [f for f in range(frames) if reached[f] and f != root]
    index[free] = np.arange(len(free))
    if free and used:
        rotations = _irls(rotations, used, index, len(free), iterations, np.radians(cauchy_deg))
    return Averaged(rotations, reached, residual_angles(rotations, pairs))


def _known(initial: np.ndarray) -> np.ndarray:
    """(F,) bool: the initial rotations that are rotations (a session marks new frames with NaN)."""
    return np.isfinite(initial).all(axis=(1, 2))


def _irls(rotations, pairs, index, unknowns, iterations, cauchy_rad):
    """Gauss-Newton on the Cauchy-weighted tangent residuals, the sparse normal equations assembled for all pairs
    at once: a pair (i, j) adds w I to blocks (j, j) and (i, i) (Q^T Q = I), -w Q to (j, i) and its
    transpose to (i, j)."""
    measured = np.stack([p.rotation for p in pairs])
    base_weight = np.array([p.weight for p in pairs], dtype=np.float64)
    ii, jj = np.array([p.i for p in pairs]), np.array([p.j for p in pairs])
    si, sj = index[ii], index[jj]  # slots, -1 for the fixed root
    eye = np.eye(3)
    slots = np.nonzero(index >= 0)[0]
    for _ in range(iterations):
        implied = rotations[jj] @ rotations[ii].transpose(0, 2, 1)  # Q, (P, 3, 3)
        residual = log_map(measured @ implied.transpose(0, 2, 1))  # ~ x_j - Q x_i
        angle = np.linalg.norm(residual, axis=-1)
        weight = base_weight / (1.0 + (angle / cauchy_rad) ** 2)
        has_i, has_j = si >= 0, sj >= 0
        both = has_i & has_j
        w = weight[:, None, None]
        blocks = [  # (row slots, column slots, 3x3 blocks)
            (sj[has_j], sj[has_j], w[has_j] * eye),
            (si[has_i], si[has_i], w[has_i] * eye),
            (sj[both], si[both], -w[both] * implied[both]),
            (si[both], sj[both], -w[both] * implied[both].transpose(0, 2, 1)),
        ]
        normal = _sparse_blocks(blocks, 3 * unknowns)
        wr = weight[:, None] * residual
        rhs = np.zeros((unknowns, 3))
        np.add.at(rhs, sj[has_j], wr[has_j])
        np.add.at(rhs, si[has_i], -np.einsum("pba,pb->pa", implied[has_i], wr[has_i]))  # -Q^T w r
        step = spsolve(normal, rhs.reshape(-1)).reshape(unknowns, 3)
        rotations = rotations.copy()
        rotations[slots] = exp_map(step[index[slots]]) @ rotations[slots]
        if np.abs(step).max() < STEP_TOLERANCE:
            break
    return rotations


def _sparse_blocks(blocks, size: int):
    """The (size, size) sparse matrix summing 3x3 `blocks` at (row slot, column slot), a tiny ridge on its diagonal
    (a frame held by one pair only is still determined, but roundoff should not make the system singular)."""
    rows, cols, vals = [], [], []
    offset_r, offset_c = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    for r, c, v in blocks:
        rows.append((3 * r[:, None, None] + offset_r).ravel())
        cols.append((3 * c[:, None, None] + offset_c).ravel())
        vals.append(v.ravel())
    diagonal = np.arange(size)
    rows.append(diagonal)
    cols.append(diagonal)
    vals.append(np.full(size, 1e-9))
    return coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(size, size)).tocsc()
