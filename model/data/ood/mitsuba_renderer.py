"""Mitsuba 3 (`scalar_rgb`): the OOD set's second renderer, a path tracer where training had OpenGL rasterisation.

The same layout and OpenCV cameras as the training renderer, drawn physically: textures are sRGB and linearised,
light bounces (MAX_DEPTH), edges are anti-aliased (a Gaussian reconstruction filter over SPP samples a pixel), the
object is a rough plastic and everything else diffuse. Lights: in a room, the key light becomes a point lamp inside
the room at the key's direction and a panel under the ceiling gives the fill (walls block any light from outside);
a lone object gets a sun and a constant sky. Intensities are set so that a white surface facing the key receives
what the training renderer gives it. The mask is the object's own coverage (a render of the object alone, box
filter, alpha >= 0.5), which the cameras never see occluded (they stay above the support, inside the room).

Cameras: Mitsuba's camera looks along +z with +x left and +y up, so its to_world is [R^T diag(-1, -1, 1) | C] of
OpenCV's world-to-camera R, t (C = -R^T t); the principal point is an offset in film fractions, of the opposite
sign to OpenCV's (c - size / 2) / size (tests/data/test_ood_val.py checks both against the training renderer).
"""

from __future__ import annotations

import numpy as np

from model.data.meshes import Mesh
from model.data.ood.layout import Layout
from model.data.ood.texturing import with_uvs
from model.data.scene_renderer import WorldLight

VARIANT = "scalar_rgb"
MAX_DEPTH = 4  # three bounces
MASK_SPP = 4
FLIP = np.diag([-1.0, -1.0, 1.0])


def _mi():
    try:
        import mitsuba as mi
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError("mitsuba is not installed: pip install 'aden-pose[ood]' (`make ood-val`)") from exc
    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)
        import drjit as dr

        dr.set_thread_count(1)  # one thread a worker process, as llvmpipe's: one process a core is fastest
    return mi


def sensor_dict(k: np.ndarray, rotation: np.ndarray, translation: np.ndarray, width: int, height: int, spp: int,
                box_filter: bool = False) -> dict:  # fmt: skip
    """A Mitsuba perspective sensor of OpenCV pixel K and world-to-camera R, t (module doc)."""
    mi = _mi()
    to_world = np.eye(4)
    to_world[:3, :3] = rotation.T @ FLIP
    to_world[:3, 3] = -rotation.T @ translation
    film = {"type": "hdrfilm", "width": width, "height": height, "pixel_format": "rgba"}
    if box_filter:
        film["rfilter"] = {"type": "box"}
    return {
        "type": "perspective",
        "fov_axis": "x",
        "fov": float(np.degrees(2 * np.arctan(width / (2 * k[0, 0])))),
        "principal_point_offset_x": float((width / 2 - k[0, 2]) / width),
        "principal_point_offset_y": float((height / 2 - k[1, 2]) / height),
        "near_clip": 0.01,
        "far_clip": 1e4,
        "to_world": mi.ScalarTransform4f(to_world.tolist()),
        "film": film,
        "sampler": {"type": "independent", "sample_count": spp},
    }


def _bitmap(texture: np.ndarray) -> dict:
    mi = _mi()
    image = np.array(texture[..., :3], dtype=np.uint8, order="C")  # a writeable copy: Mitsuba refuses read-only
    if image.shape[0] * image.shape[1] == 1:
        colour = (image.reshape(3).astype(np.float64) / 255.0) ** 2.2  # sRGB to linear, as the bitmap path does
        return {"type": "rgb", "value": colour.tolist()}
    bitmap = mi.Bitmap(image)
    bitmap.set_srgb_gamma(True)
    return {"type": "bitmap", "bitmap": bitmap, "filter_type": "bilinear", "wrap_mode": "repeat"}


def _bsdf(texture: np.ndarray, is_object: bool, light: WorldLight, tint: float) -> dict:
    reflectance = _bitmap(texture)
    if tint != 1.0:
        reflectance = {"type": "rgb", "value": [tint] * 3} if reflectance["type"] == "rgb" else reflectance
    if not is_object or light.specular < 0.05:
        return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": reflectance}}
    roughness = float(np.sqrt(2.0 / (light.shininess + 2.0)))  # Blinn-Phong exponent -> Beckmann roughness
    return {
        "type": "twosided",
        "bsdf": {"type": "roughplastic", "diffuse_reflectance": reflectance, "alpha": roughness,
                 "specular_reflectance": {"type": "rgb", "value": [min(1.0, 3.0 * light.specular)] * 3}},
    }  # fmt: skip


def mesh_shapes(mesh: Mesh, model: np.ndarray, prefix: str, is_object: bool, light: WorldLight, tint: float) -> dict:
    """{id: Mitsuba mesh} of every part of a placed mesh, in world coordinates, uvs v-flipped (Mitsuba's v runs down
    the image, OBJ's up)."""
    mi = _mi()
    shapes = {}
    rotation = model[:3, :3] / np.cbrt(abs(np.linalg.det(model[:3, :3])))
    for index, part in enumerate(mesh.parts):
        part = with_uvs(part)
        vertices = part.vertices.astype(np.float64) @ model[:3, :3].T + model[:3, 3]
        normals = part.normals.astype(np.float64) @ rotation.T
        uvs = part.uvs.astype(np.float64) * [1.0, -1.0] + [0.0, 1.0]
        props = mi.Properties()
        props["bsdf"] = mi.load_dict(_bsdf(part.texture, is_object, light, tint))
        shape = mi.Mesh(f"{prefix}{index}", len(vertices), len(part.faces), props=props, has_vertex_normals=True,
                        has_vertex_texcoords=True)  # fmt: skip
        params = mi.traverse(shape)
        floats, ints = type(params["vertex_positions"]), type(params["faces"])
        params["vertex_positions"] = floats(vertices.astype(np.float32).ravel())
        params["vertex_normals"] = floats(normals.astype(np.float32).ravel())
        params["vertex_texcoords"] = floats(uvs.astype(np.float32).ravel())
        params["faces"] = ints(part.faces.astype(np.uint32).ravel())
        params.update()
        shapes[f"{prefix}{index}"] = shape
    return shapes


def _key_irradiance(light: WorldLight) -> list[float]:
    """The training renderer's key: colour x exposure on a facing white surface; here irradiance = pi x that."""
    return [float(np.pi * c * light.exposure) for c in light.colour]


def _fill(light: WorldLight) -> float:
    return float(np.mean([*light.sky, *light.ground]) * light.exposure)


def lights(layout: Layout) -> dict:
    """The emitters of a layout (module doc)."""
    light = layout.light
    direction = np.asarray(light.direction, np.float64) / np.linalg.norm(light.direction)
    if layout.room is None:
        return {
            "sun": {"type": "directional", "direction": (-direction).tolist(),
                    "irradiance": {"type": "rgb", "value": _key_irradiance(light)}},
            "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [_fill(light)] * 3}},
        }  # fmt: skip
    room = layout.room
    inner = room["radius"] * np.cos(np.pi / room["sides"])
    distance = min(0.8 * inner / max(np.linalg.norm(direction[:2]), 1e-6), 0.85 * room["top"] / direction[2])
    lamp = direction * distance
    half = 0.3 * inner
    height = room["top"] - 0.02
    disk = half * 2 / np.sqrt(np.pi)  # the square panel as a disk of its area
    panel_radiance = _fill(light) * (height**2 + disk**2) / disk**2
    mi = _mi()
    to_world = mi.ScalarTransform4f().translate([0.0, 0.0, height]) @ mi.ScalarTransform4f().scale([half, half, 1.0])
    flip = mi.ScalarTransform4f().rotate([1.0, 0.0, 0.0], 180.0)  # the rectangle emits along +z: turn it down
    return {
        "lamp": {"type": "point", "position": lamp.tolist(),
                 "intensity": {"type": "rgb", "value": [v * distance**2 for v in _key_irradiance(light)]}},
        "panel": {"type": "rectangle", "to_world": to_world @ flip,
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [panel_radiance] * 3}}},
    }  # fmt: skip


class MitsubaRenderer:
    """Renders layouts with Mitsuba; one scene is built per sequence, each frame a sensor of its own."""

    def __init__(self, spp: int = 16) -> None:
        self.mi = _mi()
        self.spp = spp
        self.scene = None
        self.object_scene = None
        self.lone = False

    def prepare(self, layout: Layout) -> None:
        """Builds the sequence's scene and the object-alone scene its masks come from."""
        mi = self.mi
        shapes, object_shapes = {}, {}
        for i, placed in enumerate(layout.placed):
            tint = float(placed.tint[0])
            made = mesh_shapes(placed.mesh, placed.model, f"m{i}_", placed.is_object, layout.light, tint)
            shapes.update(made)
            if placed.is_object:
                object_shapes.update(made)
        self.lone = layout.room is None
        integrator = {"type": "path", "max_depth": MAX_DEPTH, "hide_emitters": self.lone}
        self.scene = mi.load_dict({"type": "scene", "integrator": integrator, **shapes, **lights(layout)})
        self.object_scene = mi.load_dict({"type": "scene", "integrator": {"type": "depth"}, **object_shapes})

    def render(self, k: np.ndarray, rotation: np.ndarray, translation: np.ndarray, width: int, height: int,
               backdrop: np.ndarray | None = None, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """(colour (H, W, 3) uint8, object mask (H, W) uint8 in {0, 255}) of one frame; `backdrop` (H, W, 3) uint8
        shows where the object does not (a lone object's frame), alpha-blended at its anti-aliased edge."""
        mi = self.mi
        sensor = mi.load_dict(sensor_dict(k, rotation, translation, width, height, self.spp))
        image = np.asarray(mi.render(self.scene, sensor=sensor, seed=seed), dtype=np.float32)
        rgb, alpha = image[..., :3], image[..., 3:4]
        if backdrop is not None:  # the object's radiance, premultiplied by coverage, over the photo (linear light)
            linear = (backdrop.astype(np.float32) / 255.0) ** 2.2
            rgb = rgb + (1.0 - np.clip(alpha, 0, 1)) * linear
        srgb = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * np.power(np.maximum(rgb, 0.0031308), 1 / 2.4) - 0.055)
        colour = (np.clip(srgb, 0, 1) * 255 + 0.5).astype(np.uint8)
        if self.lone:
            coverage = alpha[..., 0]
        else:
            mask_sensor = mi.load_dict(sensor_dict(k, rotation, translation, width, height, MASK_SPP, box_filter=True))
            coverage = np.asarray(mi.render(self.object_scene, sensor=mask_sensor, seed=seed))[..., 3]
        return colour, np.where(coverage >= 0.5, 255, 0).astype(np.uint8)
