"""Renders whole scenes (object, support, surround, props) headlessly with moderngl on EGL, one camera at a time.

What renderer.py does for a lone object, this does for a scene the camera moves through: the same OpenCV ->
OpenGL conversion (renderer.opengl_view / opengl_projection, the read-back flipped), plus

- a light fixed in the world (a room's window or lamp), with a shadow map rendered once per sequence, so the
  object casts a soft shadow on its support and does not look pasted in;
- hemisphere ambient light (sky from above, bounce from the floor) for soft lighting;
- triplanar texturing for parts without uvs (procedural objects, supports, walls, props);
- a second colour attachment holding the object's mask only: pixels where the object is the nearest surface;
- sensor noise added in the shader (a hash of the pixel and the frame), which costs nothing per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.data.meshes import Mesh
from model.data.renderer import (
    VERTEX_INPUTS,
    VERTEX_LAYOUT,
    egl_context,
    opengl_projection,
    opengl_view,
    upload_texture,
)

_VERTEX = (
    """
#version 330
uniform mat4 mvp;
uniform mat4 model;
uniform mat4 light_mvp;
"""
    + VERTEX_INPUTS
    + """out vec3 v_world;
out vec3 v_normal;
out vec3 v_obj;
out vec3 v_obj_normal;
out vec2 v_uv;
out vec4 v_light;
void main() {
    v_world = (model * vec4(in_position, 1.0)).xyz;
    v_normal = mat3(model) * in_normal;  // model is a similarity: no inverse transpose needed
    v_obj = in_position;
    v_obj_normal = in_normal;
    v_uv = in_uv;
    v_light = light_mvp * vec4(in_position, 1.0);
    gl_Position = mvp * vec4(in_position, 1.0);
}
"""
)

_FRAGMENT = """
#version 330
uniform sampler2D tex;
uniform sampler2DShadow shadow_map;
uniform float triplanar;
uniform float mirror_u;
uniform vec3 tint;
uniform float is_object;
uniform float unlit;
uniform vec3 light_dir;
uniform vec3 light_colour;
uniform vec3 sky;
uniform vec3 ground;
uniform vec3 eye;
uniform float specular;
uniform float shininess;
uniform float exposure;
uniform float noise;
uniform float seed;
in vec3 v_world;
in vec3 v_normal;
in vec3 v_obj;
in vec3 v_obj_normal;
in vec2 v_uv;
in vec4 v_light;
layout(location = 0) out vec4 f_colour;
layout(location = 1) out vec4 f_mask;

vec3 albedo() {
    if (triplanar > 0.0) {  // project along the part's own axes, blended by the normal
        vec3 w = pow(abs(normalize(v_obj_normal)), vec3(4.0));
        w /= (w.x + w.y + w.z);
        vec3 p = v_obj * triplanar;
        vec3 c = vec3(0.0);  // skip the projections that hardly count: floors and walls then cost one sample
        if (w.x > 0.02) c += texture(tex, p.yz).rgb * w.x;
        if (w.y > 0.02) c += texture(tex, p.xz).rgb * w.y;
        if (w.z > 0.02) c += texture(tex, p.xy).rgb * w.z;
        return c / max(dot(w, vec3(greaterThan(w, vec3(0.02)))), 1e-3);
    }
    vec2 uv = v_uv;
    if (mirror_u > 0.0) uv.x = 1.0 - abs(mod(uv.x, 2.0) - 1.0);  // mirrored tiles: no seam
    return texture(tex, uv).rgb;
}

float lit_fraction() {
    vec3 p = v_light.xyz / v_light.w * 0.5 + 0.5;
    if (p.x <= 0.0 || p.x >= 1.0 || p.y <= 0.0 || p.y >= 1.0 || p.z >= 1.0) return 1.0;
    float sum = 0.0;  // 2 x 2 taps of bilinear percentage-closer filtering: a soft edge, at a quarter of 4 x 4's cost
    vec2 texel = 1.0 / vec2(textureSize(shadow_map, 0));
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < 2; j++)
            sum += texture(shadow_map, vec3(p.xy + (vec2(i, j) - 0.5) * 2.0 * texel, p.z - 0.002));
    return sum / 4.0;
}

float hash(vec2 p) {
    return fract(sin(dot(p, vec2(12.9898, 78.233)) + seed * 0.61803) * 43758.5453);
}

void main() {
    vec3 a = albedo() * tint;
    vec3 n = normalize(v_normal);
    vec3 view = normalize(eye - v_world);
    if (dot(n, view) < 0.0) n = -n;  // scanned meshes are not always closed or consistently oriented
    vec3 c;
    if (unlit > 0.0) {
        c = a;
    } else {
        vec3 ambient = mix(ground, sky, 0.5 + 0.5 * n.z);
        float diffuse = max(dot(n, light_dir), 0.0) * lit_fraction();
        float spec = specular * pow(max(dot(n, normalize(light_dir + view)), 0.0), shininess) * diffuse;
        c = a * (ambient + diffuse * light_colour) + spec * light_colour;
    }
    c *= exposure;
    // A soft shoulder above 0.8: white floors under a bright key keep their texture instead of clipping flat.
    c = mix(c, 0.8 + 0.2 * (1.0 - exp(-(c - 0.8) / 0.2)), step(0.8, c));
    c += noise * 3.46 * (hash(gl_FragCoord.xy) - 0.5);  // uniform noise of standard deviation `noise`
    f_colour = vec4(clamp(c, 0.0, 1.0), 1.0);
    f_mask = vec4(is_object, 0.0, 0.0, 1.0);
}
"""

_SHADOW_VERTEX = """
#version 330
uniform mat4 light_mvp;
in vec3 in_position;
void main() { gl_Position = light_mvp * vec4(in_position, 1.0); }
"""
_SHADOW_FRAGMENT = """
#version 330
void main() { }
"""


@dataclass(frozen=True)
class WorldLight:
    """A directional light fixed in the scene's world (z up), with hemisphere ambient and a specular lobe."""

    direction: tuple[float, float, float] = (0.4, -0.3, 0.85)  # towards the light
    colour: tuple[float, float, float] = (0.8, 0.8, 0.8)
    sky: tuple[float, float, float] = (0.45, 0.45, 0.5)
    ground: tuple[float, float, float] = (0.3, 0.28, 0.25)
    specular: float = 0.15
    shininess: float = 24.0
    exposure: float = 1.0


@dataclass
class Placed:
    """A mesh put in the scene: its object-to-world matrix and how it is drawn."""

    mesh: Mesh
    model: np.ndarray  # (4, 4) object to world, a similarity
    is_object: bool = False
    casts_shadow: bool = False
    unlit: bool = False  # photos on the surround are shown as photographed, not relit
    mirror_u: bool = False
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)


def orthographic(half: float, near: float, far: float) -> np.ndarray:
    """OpenGL orthographic clip matrix of a square +-half view volume."""
    return np.array(
        [
            [1 / half, 0, 0, 0],
            [0, 1 / half, 0, 0],
            [0, 0, -2 / (far - near), -(far + near) / (far - near)],
            [0, 0, 0, 1],
        ]
    )


def light_matrix(direction: np.ndarray, centre: np.ndarray, half: float) -> np.ndarray:
    """World -> light clip (4, 4): an orthographic view along -direction covering +-half around `centre`."""
    from model.data.capture import look_at

    d = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    distance = 4 * half
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    r, t = look_at(centre + distance * d, centre, up)
    return orthographic(half, distance - 2 * half, distance + 2 * half) @ opengl_view(r, t)


class SceneRenderer:
    """One per process (an EGL context is not shared across fork). Keeps meshes and shared textures uploaded."""

    SHADOW_SIZE = 1024

    def __init__(self) -> None:
        import moderngl

        self.ctx = egl_context()
        self.program = self.ctx.program(vertex_shader=_VERTEX, fragment_shader=_FRAGMENT)
        self.shadow_program = self.ctx.program(vertex_shader=_SHADOW_VERTEX, fragment_shader=_SHADOW_FRAGMENT)
        self.program["tex"].value = 0
        self.program["shadow_map"].value = 1
        self.shadow_depth = self.ctx.depth_texture((self.SHADOW_SIZE, self.SHADOW_SIZE))
        self.shadow_depth.compare_func = "<="
        self.shadow_depth.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self.shadow_fbo = self.ctx.framebuffer(depth_attachment=self.shadow_depth)
        self._targets: dict[tuple[int, int], object] = {}
        self._meshes: dict[str, list] = {}
        self._shared: dict[str, object] = {}
        self.light_mvp_world = np.eye(4)

    def _target(self, width: int, height: int):
        if (width, height) not in self._targets:
            self._targets[(width, height)] = self.ctx.framebuffer(
                color_attachments=[
                    self.ctx.renderbuffer((width, height), 4),
                    self.ctx.renderbuffer((width, height), 1),
                ],
                depth_attachment=self.ctx.depth_renderbuffer((width, height)),
            )
        return self._targets[(width, height)]

    def _texture(self, image: np.ndarray, key: str | None):
        if key is not None and key in self._shared:
            return self._shared[key]
        texture = upload_texture(self.ctx, image)
        if key is not None:
            self._shared[key] = texture
        return texture

    def upload(self, mesh: Mesh) -> None:
        """Sends a mesh's buffers (and its textures, shared ones once per process) to the context."""
        if mesh.name in self._meshes:
            return
        parts = []
        for part in mesh.parts:
            data = np.concatenate([part.vertices, part.normals, part.uvs], axis=1).astype("f4")
            vbo = self.ctx.buffer(data.tobytes())
            ibo = self.ctx.buffer(part.faces.astype("u4").tobytes())
            vao = self.ctx.vertex_array(self.program, [(vbo, *VERTEX_LAYOUT)], index_buffer=ibo)
            shadow_vao = self.ctx.vertex_array(self.shadow_program, [(vbo, "3f 20x", "in_position")], index_buffer=ibo)
            texture = self._texture(part.texture, part.texture_key)
            owned = [] if part.texture_key is not None else [texture]
            parts.append((vao, shadow_vao, texture, part.triplanar, [vbo, ibo, vao, shadow_vao, *owned]))
        self._meshes[mesh.name] = parts

    def release(self, name: str) -> None:
        """Frees a mesh's GPU objects; shared textures stay."""
        for *_, resources in self._meshes.pop(name, []):
            for resource in resources:
                resource.release()

    def prepare_shadows(self, scene: list[Placed], light: WorldLight, centre: np.ndarray, half: float) -> None:
        """Renders the shadow map of the shadow casters once (the light and the scene do not move)."""
        self.light_mvp_world = light_matrix(np.array(light.direction), centre, half)
        self.shadow_fbo.use()
        self.shadow_fbo.clear(depth=1.0)
        for placed in scene:
            if not placed.casts_shadow:
                continue
            self.upload(placed.mesh)
            self.shadow_program["light_mvp"].write((self.light_mvp_world @ placed.model).T.astype("f4").tobytes())
            for _, shadow_vao, *_ in self._meshes[placed.mesh.name]:
                shadow_vao.render()

    def render(
        self,
        scene: list[Placed],
        k: np.ndarray,
        rotation: np.ndarray,
        translation: np.ndarray,
        width: int,
        height: int,
        light: WorldLight,
        near: float,
        far: float,
        noise: float = 0.0,
        seed: float = 0.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """(colour (H, W, 3) uint8, object mask (H, W) uint8 in {0, 255}) seen by OpenCV camera K, R, t; pixels
        no part covers are black with a 0 mask.

        Call `prepare_shadows` first for the same scene and light.
        """
        view = opengl_view(rotation, translation)
        projection = opengl_projection(k, width, height, near, far)
        p = self.program
        d = np.asarray(light.direction, dtype=np.float64)
        p["light_dir"].value = tuple((d / np.linalg.norm(d)).tolist())
        p["light_colour"].value = tuple(light.colour)
        p["sky"].value, p["ground"].value = tuple(light.sky), tuple(light.ground)
        p["specular"].value, p["shininess"].value = light.specular, light.shininess
        p["exposure"].value = light.exposure
        p["eye"].value = tuple((-rotation.T @ translation).tolist())
        p["noise"].value, p["seed"].value = noise, seed
        fbo = self._target(width, height)
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.shadow_depth.use(1)
        for placed in scene:
            self.upload(placed.mesh)
            p["mvp"].write((projection @ view @ placed.model).T.astype("f4").tobytes())
            p["model"].write(placed.model.T.astype("f4").tobytes())
            p["light_mvp"].write((self.light_mvp_world @ placed.model).T.astype("f4").tobytes())
            p["is_object"].value = 1.0 if placed.is_object else 0.0
            p["unlit"].value = 1.0 if placed.unlit else 0.0
            p["mirror_u"].value = 1.0 if placed.mirror_u else 0.0
            p["tint"].value = tuple(placed.tint)
            for vao, _, texture, triplanar, _ in self._meshes[placed.mesh.name]:
                p["triplanar"].value = float(triplanar)
                texture.use(0)
                vao.render()
        rgba = np.frombuffer(fbo.read(components=4, attachment=0), dtype=np.uint8).reshape(height, width, 4)[::-1]
        mask = np.frombuffer(fbo.read(components=1, attachment=1), dtype=np.uint8).reshape(height, width)[::-1]
        return np.ascontiguousarray(rgba[..., :3]), np.where(mask > 127, 255, 0).astype(np.uint8)
