"""The images of the OOD set's backdrops and textures, from sources training never read (model/data/textures.py and
capture.py read LIBERO's and robosuite's materials and the photos shipped in scikit-image, scikit-learn, matplotlib).

- Debian's wallpaper packages: mate-backgrounds (photographs and abstract art) and gnome-backgrounds (abstract art);
- Debian's gimp-data: GIMP's seamless patterns (wood, stone, fabric, paper, ...), read from their .pat files;
- procedural noise: OpenSimplex fBm fields (PyPI opensimplex), colour-mapped per use.

Each image is named by a key "package:path inside its folder" (no machine path), so cards and render.json files read
the same everywhere. Every list is sorted: a render depends on the order.
"""

from __future__ import annotations

import struct
import subprocess
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

MAX_SIDE = 384  # frames are 224 px: bigger sources cost load time only
NOISE_SIZE = 160  # noise fields are smooth: upsampled by the texture filter
NOISE_FIELDS = 16  # a fixed bank of fields; each use draws its own colours
APT_HINT = "apt-get install gimp-data mate-backgrounds gnome-backgrounds assimp-testmodels (or `make ood-val`)"


@dataclass(frozen=True)
class Source:
    """A Debian package's image folder."""

    package: str
    folder: Path
    patterns: tuple[str, ...]


SOURCES = {
    "gimp-data": Source("gimp-data", Path("/usr/share/gimp/2.0/patterns"), ("*/*.pat",)),
    "mate-backgrounds": Source("mate-backgrounds", Path("/usr/share/backgrounds/mate"), ("*/*.jpg", "*/*.png")),
    "gnome-backgrounds": Source("gnome-backgrounds", Path("/usr/share/backgrounds/gnome"), ("*.webp", "*.jpg")),
}
# Left out: mate's larger copies of one picture (Elephants_3840x2160, _5640x3172), GIMP's 1-2 px stripes (they alias
# to grey at frame scale), and the transparent wallpaper (its alpha is no picture).
_SKIP = ("_3840x2160", "_5640x3172", "Stripes1px", "Stripes2px", "Transparent")
# Floors and table tops: GIMP's material-like pattern folders.
FLOOR_FOLDERS = ("Wood", "Stone", "Paper", "Fabric", "Animal")


def _files(name: str) -> list[tuple[str, Path]]:
    source = SOURCES[name]
    if not source.folder.is_dir():
        raise FileNotFoundError(f"{source.package} is not installed ({source.folder} missing): {APT_HINT}")
    found = sorted({p for pattern in source.patterns for p in source.folder.glob(pattern)})
    return [(f"{name}:{p.relative_to(source.folder)}", p) for p in found if not any(s in p.name for s in _SKIP)]


@lru_cache(maxsize=1)
def image_files() -> dict[str, Path]:
    """Key -> path of every backdrop / texture image of the Debian sources (FileNotFoundError if one is missing)."""
    return {key: path for name in SOURCES for key, path in _files(name)}


def keys(role: str) -> tuple[str, ...]:
    """The image keys of a role: "photo" (lone-object backdrops: the wallpapers), "wall" (wallpapers and patterns),
    "floor" (material-like patterns) or "print" (patterns printed on untextured objects)."""
    every = sorted(image_files())
    wallpapers = [k for k in every if not k.startswith("gimp-data:")]
    patterns = [k for k in every if k.startswith("gimp-data:")]
    floors = [k for k in patterns if k.split(":", 1)[1].split("/")[0] in FLOOR_FOLDERS]
    table = {"photo": wallpapers, "wall": wallpapers + patterns, "floor": floors, "print": patterns}
    if role not in table:
        raise ValueError(f"unknown image role {role!r}; choose one of {sorted(table)}")
    return tuple(table[role])


def read_gimp_pattern(path: Path) -> np.ndarray:
    """A GIMP .pat file (big-endian header: size, version, width, height, bytes per pixel, 'GPAT', name; then the
    pixels) -> (H, W, 3) uint8."""
    data = path.read_bytes()
    header, _, width, height, depth = struct.unpack(">5I", data[:20])
    if data[20:24] != b"GPAT" or depth not in (1, 2, 3, 4):
        raise ValueError(f"{path} is not a GIMP pattern")
    pixels = np.frombuffer(data[header : header + width * height * depth], np.uint8).reshape(height, width, depth)
    if depth <= 2:  # grey (+ alpha)
        return np.repeat(pixels[..., :1], 3, axis=2).copy()
    return pixels[..., :3].copy()


@lru_cache(maxsize=128)
def load_image(key: str) -> np.ndarray:
    """(H, W, 3) uint8 of an image key, at most MAX_SIDE on a side."""
    from PIL import Image

    path = image_files()[key]
    if path.suffix == ".pat":
        return read_gimp_pattern(path)
    with Image.open(path) as img:
        image = img.convert("RGB")
        if max(image.size) > MAX_SIDE:
            image.thumbnail((MAX_SIDE, MAX_SIDE), Image.Resampling.LANCZOS)
        return np.ascontiguousarray(np.asarray(image, dtype=np.uint8))


def mirror_tile(image: np.ndarray) -> np.ndarray:
    """The image and its mirror copies, 2 x 2: tiled with repeat, any picture then closes without a seam."""
    top = np.concatenate([image, image[:, ::-1]], axis=1)
    return np.ascontiguousarray(np.concatenate([top, top[::-1]], axis=0))


@lru_cache(maxsize=NOISE_FIELDS)
def noise_field(index: int) -> np.ndarray:
    """OpenSimplex fBm field `index` of the fixed bank, (NOISE_SIZE, NOISE_SIZE) float32 in [0, 1]."""
    from opensimplex import OpenSimplex

    generator = OpenSimplex(seed=0x0D0 + index)
    rng = np.random.default_rng([0x0D0, index])
    base = rng.uniform(1.5, 6.0)  # features per texture side
    coords = np.linspace(0.0, 1.0, NOISE_SIZE, endpoint=False)
    field = np.zeros((NOISE_SIZE, NOISE_SIZE))
    for octave in range(3):
        f = base * 2**octave
        field += 0.5**octave * generator.noise2array(coords * f + 17.0 * octave, coords * f)
    field = (field - field.min()) / max(float(np.ptp(field)), 1e-9)
    return field.astype(np.float32)


def noise_texture(rng: np.random.Generator) -> tuple[np.ndarray, str]:
    """(texture (H, W, 3) uint8, key): a noise field of the bank mapped through 2-3 random colours."""
    index = int(rng.integers(NOISE_FIELDS))
    field = noise_field(index)
    stops = rng.integers(15, 240, size=(int(rng.integers(2, 4)), 3)).astype(np.float32)
    position = field * (len(stops) - 1)
    low = np.minimum(position.astype(int), len(stops) - 2)
    w = (position - low)[..., None]
    texture = (1 - w) * stops[low] + w * stops[low + 1]
    return mirror_tile(texture.astype(np.uint8)), f"opensimplex:field{index}"


def debian_versions() -> dict[str, str]:
    """Installed versions of the Debian packages read here ("not installed" where dpkg does not know one)."""
    out = {}
    for package in (*SOURCES, "assimp-testmodels"):
        try:
            result = subprocess.run(
                ["dpkg-query", "-W", "-f=${Version}", package], capture_output=True, text=True, check=False
            )
            out[package] = result.stdout.strip() or "not installed"
        except FileNotFoundError:
            out[package] = "unknown (no dpkg)"
    return out
