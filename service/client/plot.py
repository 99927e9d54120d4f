"""Figures of an estimate: the cameras as frustums in 3D, and each image's rotation hypotheses on a sphere.

The sphere panels follow Implicit-PDF / RelPose's way of drawing a distribution on SO(3): each
hypothesis is a dot at the direction its camera looks (Mollweide projection), coloured by the camera's
roll about that direction and sized by its probability; each mode's representative is a numbered black square
(its probability and spread in the legend); the ground truth, when known, is a ring.
The display frame is the first camera's, turned so that it looks at longitude 0, latitude 0 and its
up (-y in OpenCV axes) is north: cameras orbiting the object level with it move along the equator.
matplotlib is an optional dependency (`pip install aden-pose[client]`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from service.client.export import Intrinsics
from service.client.results import ImageEstimate, PoseEstimate, PoseServiceError

Pose = tuple[np.ndarray, np.ndarray]  # world-to-camera (R (3, 3), t (3)), OpenCV axes
# Display axes from world (first-camera) axes: east = x, north = -y (up), the view direction z = longitude 0.
_DISPLAY = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _pyplot():
    try:
        import matplotlib
    except ImportError as error:
        raise PoseServiceError("bad_input", "plots need matplotlib: pip install 'aden-pose[client]'") from error
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def sphere_coordinates(rotation: np.ndarray) -> tuple[float, float, float]:
    """(longitude, latitude, roll) in radians of a world-to-camera rotation, in the display frame."""
    view = _DISPLAY @ rotation[2]  # the camera's z axis (viewing direction) in world axes is R's third row
    right = _DISPLAY @ rotation[0]
    longitude = math.atan2(view[1], view[0])
    latitude = math.asin(float(np.clip(view[2], -1.0, 1.0)))
    north = np.array([0.0, 0.0, 1.0])
    if abs(view[2]) > 0.99:  # looking straight up or down: measure the roll against east instead
        north = np.array([0.0, 1.0, 0.0])
    east = np.cross(north, view)
    east /= np.linalg.norm(east)
    up = np.cross(view, east)
    return longitude, latitude, math.atan2(float(right @ up), float(right @ east))


def align_ground_truth(truth: Sequence[Pose], predicted: Sequence[Pose]) -> list[Pose]:
    """Ground-truth poses in the prediction's frame: relative to the first camera, scale matched by distances."""
    r1, t1 = truth[0]
    c1 = -r1.T @ t1
    rotations = [r @ r1.T for r, _ in truth]
    centres = [r1 @ (-r.T @ t - c1) for r, t in truth]  # in camera 1's axes, camera 1 at the origin
    predicted_centres = [-r.T @ t for r, t in predicted]
    spread = sum(float(np.linalg.norm(c)) for c in centres[1:])
    target = sum(float(np.linalg.norm(c - predicted_centres[0])) for c in predicted_centres[1:])
    scale = target / spread if spread > 1e-9 else 1.0
    aligned = []
    for rotation, centre in zip(rotations, centres, strict=True):
        world_centre = predicted_centres[0] + scale * centre
        aligned.append((rotation, -rotation @ world_centre))
    return aligned


def _shown(points: np.ndarray) -> np.ndarray:
    """World (first-camera, OpenCV) points as plotted: x, z (depth) and -y (up) on matplotlib's x, y, z."""
    points = np.asarray(points, dtype=np.float64)
    return np.stack([points[..., 0], points[..., 2], -points[..., 1]], axis=-1)


def _frustum(ax, rotation: np.ndarray, translation: np.ndarray, size: float, aspect: float, **style) -> None:
    centre = -rotation.T @ translation
    half_w, half_h = size * 0.5, size * 0.5 / aspect
    corners_cam = np.array(
        [[-half_w, -half_h, size], [half_w, -half_h, size], [half_w, half_h, size], [-half_w, half_h, size]]
    )
    corners = corners_cam @ rotation + centre  # rows: R^T x + c
    top = (corners[0] + corners[1]) / 2  # the image's top edge (y down): a tick shows which way is up
    tick = top + (top - (corners[2] + corners[3]) / 2) * 0.3
    centre, corners, top, tick = _shown(centre), _shown(corners), _shown(top), _shown(tick)
    for corner in corners:
        ax.plot(*zip(centre, corner, strict=True), **style)
    ring = np.vstack([corners, corners[:1]])
    ax.plot(ring[:, 0], ring[:, 1], ring[:, 2], **style)
    ax.plot(*zip(top, tick, strict=True), **style)


def _set_equal(ax, points: np.ndarray) -> None:
    low, high = points.min(axis=0), points.max(axis=0)
    middle, radius = (low + high) / 2, max(float((high - low).max()) / 2, 1e-3) * 1.15
    ax.set_xlim(middle[0] - radius, middle[0] + radius)
    ax.set_ylim(middle[1] - radius, middle[1] + radius)
    ax.set_zlim(middle[2] - radius, middle[2] + radius)


def _draw_modes(ax, image: ImageEstimate) -> None:
    """Each mode's representative: a numbered hollow square, area ~ its probability; legend: probability, spread."""
    for k, mode in enumerate(image.modes, start=1):
        lon, lat, _ = sphere_coordinates(mode.rotation)
        ax.scatter(
            [lon],
            [lat],
            s=60 + 900 * mode.probability,
            marker="s",
            facecolors="none",
            edgecolors="black",
            linewidths=1.2,
            label=f"{k}: p {mode.probability:.2f}, ±{mode.spread_deg:.0f}°",
        )
        ax.annotate(str(k), (lon, lat), xytext=(4, 4), textcoords="offset points", fontsize=7)
    if image.modes:
        legend = ax.legend(fontsize=6, loc="lower center", bbox_to_anchor=(0.5, -0.45), ncol=2, frameon=False)
        for handle in legend.legend_handles:  # one marker size in the legend, whatever the mode's probability
            handle.set_sizes([20])


def plot_estimate(
    estimate: PoseEstimate,
    out: Path,
    ground_truth: Sequence[Pose] | None = None,
    intrinsics: Sequence[Intrinsics] | None = None,
    title: str | None = None,
) -> Path:
    """Writes a PNG: the best cameras in 3D (ground truth dashed), and one sphere of hypotheses per image."""
    plt = _pyplot()
    count = len(estimate.images)
    if ground_truth is not None and len(ground_truth) != count:
        raise PoseServiceError("bad_input", f"ground truth has {len(ground_truth)} poses, the estimate {count} images")
    colours = plt.get_cmap("tab10")
    best = [(image.best.rotation, image.best.translation) for image in estimate.images]
    truth = align_ground_truth(ground_truth, best) if ground_truth is not None else None

    columns = min(count, 5)
    rows = math.ceil(count / columns)
    figure = plt.figure(figsize=(6 + 3.2 * columns, max(5.5, 2.3 * rows + 1)), dpi=100)
    grid = figure.add_gridspec(rows, columns + 2)
    ax3d = figure.add_subplot(grid[:, :2], projection="3d")
    centres = np.array([-r.T @ t for r, t in best] + ([-r.T @ t for r, t in truth] if truth else []))
    spread = float(np.linalg.norm(centres.max(axis=0) - centres.min(axis=0)))
    size = 0.18 * max(spread, 1.0)
    for index, (rotation, translation) in enumerate(best):
        k = intrinsics[index] if intrinsics else None
        aspect = k.width / k.height if k else 4 / 3
        colour = colours(index % 10)
        _frustum(ax3d, rotation, translation, size, aspect, color=colour, linewidth=1.6)
        ax3d.text(*_shown(-rotation.T @ translation), f" {index}", color=colour, fontsize=9)
        if truth:
            _frustum(ax3d, *truth[index], size, aspect, color="black", linewidth=0.9, linestyle="--")
    ax3d.scatter(0, 0, 0, color="grey", marker="*", s=60)  # the object: the origin, 1 in front of camera 0
    _set_equal(ax3d, _shown(np.vstack([centres, np.zeros((1, 3))])))
    ax3d.set_xlabel("x")
    ax3d.set_ylabel("z (camera 0 looks along)")
    ax3d.set_zlabel("-y (up)")
    ax3d.set_title("cameras (best hypothesis" + (", truth dashed)" if truth else ")"), fontsize=10)

    hsv = plt.get_cmap("hsv")
    for index, image in enumerate(estimate.images):
        ax = figure.add_subplot(grid[index // columns, 2 + index % columns], projection="mollweide")
        coords = np.array([sphere_coordinates(h.rotation) for h in image.hypotheses])
        probabilities = np.array([h.probability for h in image.hypotheses])
        ax.scatter(
            coords[:, 0],
            coords[:, 1],
            s=np.minimum(10 + 2500 * probabilities, 700),  # area ~ probability, as in Implicit-PDF's figures
            c=hsv((coords[:, 2] + math.pi) / (2 * math.pi)),
            alpha=0.75,
            edgecolors="none",
        )
        _draw_modes(ax, image)
        if truth:
            lon, lat, roll = sphere_coordinates(truth[index][0])
            ax.scatter(
                [lon], [lat], s=420, facecolors="none", edgecolors=[hsv((roll + math.pi) / (2 * math.pi))], linewidths=2
            )
        ax.set_xticklabels([])
        ax.set_yticklabels([])
        ax.grid(True, alpha=0.4)
        label = f"{index}: {image.name}"[:28]
        summary = f"p(best) = {image.best.probability:.3f}"
        if image.mass_within_15deg is not None:
            summary += f", within 15° {image.mass_within_15deg:.3f}" + (", symmetric" if image.symmetric else "")
        ax.set_title(f"{label}\n{summary}", fontsize=8, color=colours(index % 10))
    confidence = f"; set confidence {estimate.confidence:.3f}" if estimate.confidence is not None else ""
    figure.suptitle(
        title
        or f"{estimate.model.name} {estimate.model.preset}: view direction (dot), roll (colour), probability (size), "
        f"modes (numbered squares){confidence}",
        fontsize=10,
    )
    figure.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out)
    plt.close(figure)
    return out
