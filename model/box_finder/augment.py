"""Batched augmentation of whole photos and their masks, for a finder that holds on photos unlike the renders.

Geometry: a random zoom (the object larger or smaller in the frame), aspect change, shift and mirror, the same warp
for the photo and its mask. Photometry (CosyPose's recipe for training on renders: Labbe et al. 2020): brightness,
contrast, saturation (down to grey), per-channel gain, gamma, blur and noise. Backdrops: on a share of the photos
everything but the object is replaced by procedural colour noise, so that "the object" is learned as the thing
the capture is of, not as what the renders' rooms are not.
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

from model.preprocess import IMAGENET_MEAN, IMAGENET_STD

ZOOM_RANGE = (0.55, 1.15)  # the visible share of the photo's side: < 1 zooms in
ASPECT_RANGE = (0.8, 1.25)
BACKDROP_SHARE = 0.25
BLUR_SHARE, NOISE_SHARE, GREY_SHARE = 0.3, 0.3, 0.1
_MEAN = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
_STD = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)


def _warp(photos: torch.Tensor, masks: torch.Tensor, size: int, generator: torch.Generator):
    batch = photos.shape[0]
    u = lambda low, high: low + (high - low) * torch.rand(batch, generator=generator)  # noqa: E731
    zoom = u(*ZOOM_RANGE)
    aspect = torch.exp(u(math.log(ASPECT_RANGE[0]), math.log(ASPECT_RANGE[1])))
    sx, sy = zoom * aspect.sqrt(), zoom / aspect.sqrt()
    flip = torch.where(torch.rand(batch, generator=generator) < 0.5, -1.0, 1.0)
    # The window's centre may move as far as keeps it over the photo (or centred, when zoomed out).
    tx = u(-1.0, 1.0) * (1 - sx).clamp(min=0)
    ty = u(-1.0, 1.0) * (1 - sy).clamp(min=0)
    theta = torch.zeros(batch, 2, 3)
    theta[:, 0, 0], theta[:, 0, 2] = sx * flip, tx
    theta[:, 1, 1], theta[:, 1, 2] = sy, ty
    grid = F.affine_grid(theta, [batch, 1, size, size], align_corners=False)
    both = torch.cat([photos, masks], dim=1)
    warped = F.grid_sample(both, grid, mode="bilinear", padding_mode="border", align_corners=False)
    return warped[:, :3], warped[:, 3:]


def _procedural_backdrop(batch: int, size: int, generator: torch.Generator) -> torch.Tensor:
    cells = int(torch.randint(2, 17, (), generator=generator))
    coarse = torch.rand(batch, 3, cells, cells, generator=generator)
    smooth = F.interpolate(coarse, size=(size, size), mode="bicubic", align_corners=False)
    fine = 0.15 * torch.randn(batch, 1, size, size, generator=generator)
    return (smooth + fine).clamp(0, 1)


def _photometric(rgb: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    batch = rgb.shape[0]
    r = lambda *shape: torch.rand(*shape, generator=generator)  # noqa: E731
    rgb = rgb * (0.7 + 0.6 * r(batch, 1, 1, 1)) * (0.9 + 0.2 * r(batch, 3, 1, 1))
    mean = rgb.mean(dim=(1, 2, 3), keepdim=True)
    rgb = (rgb - mean) * (0.6 + 0.8 * r(batch, 1, 1, 1)) + mean
    grey = rgb.mean(dim=1, keepdim=True)
    saturation = torch.where(r(batch, 1, 1, 1) < GREY_SHARE, 0.0, 0.4 + 1.1 * r(batch, 1, 1, 1))
    rgb = ((rgb - grey) * saturation + grey).clamp(0, 1)
    rgb = rgb ** torch.exp((r(batch, 1, 1, 1) - 0.5) * 0.7)
    if bool(r(()) < BLUR_SHARE):
        sigma = 0.4 + 1.2 * float(r(()))
        taps = torch.arange(-3, 4, dtype=torch.float32)
        kernel = torch.exp(-(taps**2) / (2 * sigma**2))
        kernel = (kernel / kernel.sum()).view(1, 1, 1, 7).repeat(3, 1, 1, 1)
        rgb = F.conv2d(F.pad(rgb, (3, 3, 0, 0), mode="replicate"), kernel, groups=3)
        rgb = F.conv2d(F.pad(rgb, (0, 0, 3, 3), mode="replicate"), kernel.transpose(2, 3), groups=3)
    if bool(r(()) < NOISE_SHARE):
        rgb = rgb + 0.05 * r(batch, 1, 1, 1) * torch.randn(rgb.shape, generator=generator)
    return rgb.clamp(0, 1)


def augment(
    photos: torch.Tensor, masks: torch.Tensor, size: int, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """uint8 photos (B, S0, S0, 3) and masks (B, S0, S0) -> ImageNet-normalised photos (B, 3, size, size) and
    masks in [0, 1] (B, 1, size, size), each photo warped, recoloured and maybe set on a procedural backdrop."""
    rgb = photos.permute(0, 3, 1, 2).float() / 255.0
    alpha = masks[:, None].float() / 255.0
    rgb, alpha = _warp(rgb, alpha, size, generator)
    swap = (torch.rand(len(rgb), 1, 1, 1, generator=generator) < BACKDROP_SHARE).float()
    backdrop = _procedural_backdrop(len(rgb), size, generator)
    rgb = rgb * (1 - swap * (1 - alpha)) + backdrop * swap * (1 - alpha)
    rgb = _photometric(rgb, generator)
    return (rgb - _MEAN) / _STD, alpha


def plain(photos: torch.Tensor, size: int) -> torch.Tensor:
    """uint8 photos (B, S0, S0, 3) -> normalised (B, 3, size, size), no augmentation (validation)."""
    rgb = photos.permute(0, 3, 1, 2).float() / 255.0
    rgb = F.interpolate(rgb, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return (rgb - _MEAN) / _STD
