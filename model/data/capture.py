"""What a CO3D-like capture looks like: the hand-held camera path, the lighting and the background.

CO3D's videos are taken walking around an object with a phone: one loop (or a little more) in
azimuth, a wandering elevation and distance, the object kept roughly centred, the phone rolled a
little. Every number is drawn from the sequence's own generator, so a sequence depends only on the
seed and its name, not on which worker rendered it or in which order.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from model.data.renderer import Light


@dataclass(frozen=True)
class CaptureConfig:
    """Ranges of the capture's random draws (degrees where angular), with the reason for each."""

    elevation: tuple[float, float] = (5.0, 55.0)  # CO3D's walkers hold the phone above the object, rarely below
    elevation_wobble: float = 12.0  # amplitude of the slow up-down drift along the loop
    sweep: tuple[float, float] = (300.0, 400.0)  # azimuth covered: about one loop
    fov: tuple[float, float] = (45.0, 70.0)  # horizontal field of view of phone cameras, zoom included
    fill: tuple[float, float] = (0.3, 0.65)  # object's bounding-sphere radius over half the shorter image side
    distance_wobble: float = 0.12  # relative change of distance along the loop
    aim_jitter: float = 0.12  # look-at point offset, in object radii (the object is never perfectly centred)
    roll: float = 6.0  # std of the camera's roll about its axis
    principal_jitter: float = 0.015  # principal point offset, as a fraction of the image size
    min_elevation: float = -10.0  # lowest elevation after the wobble (scenes: above the support's plane)


# Data v2's captures: the object stands on a support, so the camera stays above it, and fills a little more of
# the frame (a scene around it shows in every photo).
SCENE_CAPTURE = CaptureConfig(elevation=(8.0, 50.0), fill=(0.35, 0.7), min_elevation=4.0)


def _rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def look_at(centre: np.ndarray, target: np.ndarray, up: np.ndarray, roll: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV world-to-camera (R (3, 3), t (3,)) of a camera at `centre` looking at `target`, image y ~ -up.

    `roll` (radians) turns the camera about its viewing axis.
    """
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight along `up`: any horizontal x will do
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    r = _rotation_about(np.array([0.0, 0.0, 1.0]), roll) @ r
    return r, -r @ centre


def _smooth_noise(rng: np.random.Generator, n: int, amplitude: float) -> np.ndarray:
    """A slow random curve over n samples: two random low-frequency sines."""
    s = np.linspace(0.0, 1.0, n)
    out = np.zeros(n)
    for freq in (1.0, 2.0):
        out += rng.uniform(-1, 1) * np.sin(2 * np.pi * (freq * s + rng.uniform()))
    return amplitude * out / 2


def sample_trajectory(
    rng: np.random.Generator, num_frames: int, width: int, height: int, config: CaptureConfig = CaptureConfig()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cameras around a unit-radius object at the origin, z up: (K (3, 3), R (F, 3, 3), t (F, 3)), OpenCV."""
    fov = np.radians(rng.uniform(*config.fov))
    f = width / 2 / np.tan(fov / 2)
    cx = width / 2 + rng.normal(0, config.principal_jitter) * width
    cy = height / 2 + rng.normal(0, config.principal_jitter) * height
    k = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    fill = rng.uniform(*config.fill)
    base_distance = f / (fill * min(width, height) / 2)  # a unit sphere then spans `fill` of the half-side
    direction = rng.choice([-1.0, 1.0])
    azimuth = rng.uniform(0, 2 * np.pi) + direction * np.radians(rng.uniform(*config.sweep)) * np.linspace(
        0, 1, num_frames, endpoint=False
    )
    azimuth += rng.normal(0, np.radians(1.5), num_frames)  # uneven walking speed
    elevation = np.radians(
        np.clip(
            rng.uniform(*config.elevation) + _smooth_noise(rng, num_frames, config.elevation_wobble),
            config.min_elevation,
            80,
        )
    )
    distance = base_distance * (1 + _smooth_noise(rng, num_frames, config.distance_wobble))
    aim = rng.normal(0, config.aim_jitter, 3) + np.stack(
        [_smooth_noise(rng, num_frames, config.aim_jitter) for _ in range(3)], axis=1
    )
    roll = np.radians(rng.normal(0, config.roll) + _smooth_noise(rng, num_frames, config.roll / 2))
    up = np.array([0.0, 0.0, 1.0])
    rotations, translations = [], []
    for i in range(num_frames):
        c = distance[i] * np.array(
            [np.cos(elevation[i]) * np.cos(azimuth[i]), np.cos(elevation[i]) * np.sin(azimuth[i]), np.sin(elevation[i])]
        )
        r, t = look_at(c, aim[i], up, roll[i])
        rotations.append(r)
        translations.append(t)
    return k, np.stack(rotations), np.stack(translations)


def sample_light(rng: np.random.Generator) -> Light:
    """A key light from above and in front of the camera, of random colour temperature and strength."""
    azimuth, elevation = rng.uniform(-np.pi, np.pi), rng.uniform(np.radians(20), np.radians(70))
    # Camera axes: x right, y down, z forward; the light shines from the camera's side (z < 0) and above (y < 0).
    direction = (
        np.cos(elevation) * np.sin(azimuth),
        -np.sin(elevation),
        -abs(np.cos(elevation) * np.cos(azimuth)) - 0.3,
    )
    warmth = rng.uniform(-0.12, 0.12)
    strength = rng.uniform(0.8, 1.15)
    colour = tuple(float(np.clip(strength * (1 + s * warmth), 0, 1.3)) for s in (1.0, 0.0, -1.0))
    return Light(
        direction=tuple(float(v) for v in direction),
        colour=colour,  # type: ignore[arg-type]
        ambient=float(rng.uniform(0.25, 0.55)),
        specular=float(rng.uniform(0.0, 0.35)),
        shininess=float(rng.uniform(8, 64)),
    )


# Real photographs shipped inside installed packages (shared/reference/data.md), by package and file.
_PHOTOS = {
    "skimage": [
        "data/astronaut.png", "data/coffee.png", "data/chelsea.png", "data/rocket.jpg", "data/motorcycle_left.png",
        "data/motorcycle_right.png", "data/hubble_deep_field.jpg", "data/brick.png", "data/grass.png",
        "data/gravel.png", "data/camera.png", "data/moon.png",
    ],
    "sklearn": ["datasets/images/china.jpg", "datasets/images/flower.jpg"],
    "matplotlib": ["mpl-data/sample_data/grace_hopper.jpg"],
}  # fmt: skip


@lru_cache(maxsize=1)
def background_photos() -> tuple[Path, ...]:
    """Paths of the shipped photos that are installed here; scikit-image's are required."""
    import importlib.util

    found = []
    for package, files in _PHOTOS.items():
        spec = importlib.util.find_spec(package)
        if spec is None or not spec.submodule_search_locations:
            if package == "skimage":
                raise ModuleNotFoundError("scikit-image is needed for background photos: pip install scikit-image")
            continue
        base = Path(next(iter(spec.submodule_search_locations)))
        found += [base / f for f in files if (base / f).is_file()]
    return tuple(found)


@lru_cache(maxsize=16)
def _load_photo(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as img:
        return np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0


class Background:
    """One photo per sequence, panned as the camera walks around, so the background moves like a real one."""

    def __init__(self, rng: np.random.Generator, width: int, height: int) -> None:
        photos = background_photos()
        photo = _load_photo(photos[int(rng.integers(len(photos)))])
        if rng.uniform() < 0.5:
            photo = photo[:, ::-1]
        # Grey photos get a random tint; all get a random exposure.
        tint = rng.uniform(0.75, 1.25, 3) if np.allclose(photo[..., 0], photo[..., 1]) else np.ones(3)
        self.photo = np.clip(photo * tint * rng.uniform(0.7, 1.2), 0, 1).astype(np.float32)
        self.width, self.height = width, height
        ph, pw = self.photo.shape[:2]
        self.crop = float(rng.uniform(0.55, 0.9)) * min(pw / width, ph / height)  # source pixels per output pixel
        self.y0 = float(rng.uniform(0, ph - self.crop * height))

    def frame(self, azimuth_fraction: float) -> np.ndarray:
        """(H, W, 3) float32 background for a camera that has walked `azimuth_fraction` of a loop."""
        ph, pw = self.photo.shape[:2]
        span = pw - self.crop * self.width
        # Back and forth across the photo over one loop (a triangle wave), so the pan never jumps.
        phase = abs((azimuth_fraction % 1.0) * 2 - 1)
        x0 = phase * span
        xs = np.clip((x0 + self.crop * (np.arange(self.width) + 0.5)).astype(int), 0, pw - 1)
        ys = np.clip((self.y0 + self.crop * (np.arange(self.height) + 0.5)).astype(int), 0, ph - 1)
        return self.photo[ys[:, None], xs[None, :]]
