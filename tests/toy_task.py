"""A small honest pose task for learning tests: pictures of a rotated, coloured 3D frame.

Each image shows the object's x, y and z axes (red, green, blue) as seen by a camera with rotation
R_i, brightness growing with depth so that the picture determines R_i. A set's targets are the
relative rotations R_i R_1^T of the project's convention, so no constant output can score well.

`fixed_reference=True` puts camera 1 at the identity: image 2 then shows its own relative rotation,
which a tiny network learns in a few hundred steps. With a random reference the network must also
compose two images' rotations, which takes it thousands of steps (a collapse to one mean rotation first).
"""

from __future__ import annotations

import torch

from model.geometry import random_rotations, relative_to_first


def render_axes(rotations: torch.Tensor, size: int = 32, sigma: float = 1.2) -> torch.Tensor:
    """(K, 3, 3) world-to-camera rotations -> (K, 3, size, size) images, channel k = axis k."""
    steps = torch.linspace(0.15, 1.0, 10)
    axes = rotations.transpose(-1, -2)  # row k = world axis k in camera coordinates
    points = steps[None, None, :, None] * axes[:, :, None, :]  # (K, 3 axes, 10, 3)
    u = (points[..., 0] * 0.42 + 0.5) * size  # orthographic: x right
    v = (points[..., 1] * 0.42 + 0.5) * size  # y down
    brightness = 0.6 + 0.4 * points[..., 2]  # depth cue: nearer is dimmer
    grid = torch.arange(size, dtype=torch.float32) + 0.5
    du = (grid[None, None, None, :] - u[..., None]) ** 2  # (K, 3, 10, size)
    dv = (grid[None, None, None, :] - v[..., None]) ** 2
    blobs = torch.exp(-(dv[..., :, None] + du[..., None, :]) / (2 * sigma**2))  # (K, 3, 10, size, size)
    return (blobs * brightness[..., None, None]).sum(2) - 0.5


def make_sets(
    count: int, views: int, generator: torch.Generator, size: int = 32, fixed_reference: bool = False
) -> dict[str, torch.Tensor]:
    rotations = random_rotations((count, views), generator=generator)
    if fixed_reference:
        rotations[:, 0] = torch.eye(3)
    images = render_axes(rotations.flatten(0, 1), size).view(count, views, 3, size, size)
    relative, _ = relative_to_first(rotations, torch.zeros(count, views, 3))
    return {
        "images": images,
        "crop_params": torch.zeros(count, views, 3),
        "rotations": relative,
        "translations": torch.tensor([0.0, 0.0, 1.0]).expand(count, views, 3).clone(),
        "mask": torch.ones(count, views, dtype=torch.bool),
    }
