"""A headless CPU rasteriser: moderngl on an EGL context (Mesa's llvmpipe where there is no GPU).

It takes exact OpenCV cameras (K in pixels, world-to-camera R, t) and returns a colour image and a
soft coverage mask. Pixel coordinates are continuous (pixel (i, j) covers [j, j+1) x [i, i+1)), the
same convention as model/data/co3d_format.py, so a point at (u, v) = K X / Z lands in pixel (floor v, floor u).

The OpenCV -> OpenGL traps (shared/reference/data.md): the view matrix is diag(1, -1, -1, 1) [R | t];
the projection is built from K; the read-back image is flipped vertically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.data.meshes import Mesh

# The vertex attributes of every mesh part (interleaved position, normal, uv), shared with scene_renderer.py.
VERTEX_INPUTS = """in vec3 in_position;
in vec3 in_normal;
in vec2 in_uv;
"""
VERTEX_LAYOUT = ("3f 3f 2f", "in_position", "in_normal", "in_uv")

_VERTEX_SHADER = (
    """
#version 330
uniform mat4 mvp;
uniform mat4 model_view;
"""
    + VERTEX_INPUTS
    + """out vec3 v_normal;
out vec3 v_position;
out vec2 v_uv;
void main() {
    vec4 p = model_view * vec4(in_position, 1.0);
    v_position = p.xyz;
    v_normal = mat3(model_view) * in_normal;
    v_uv = in_uv;
    gl_Position = mvp * vec4(in_position, 1.0);
}
"""
)

# Lambert + Blinn-Phong with one directional light, in eye space; back faces lit with a flipped normal
# (scanned meshes are not always closed or consistently oriented). Output premultiplied by coverage.
_FRAGMENT_SHADER = """
#version 330
uniform sampler2D tex;
uniform vec3 light_dir;
uniform vec3 light_colour;
uniform float ambient;
uniform float specular;
uniform float shininess;
in vec3 v_normal;
in vec3 v_position;
in vec2 v_uv;
out vec4 f_colour;
void main() {
    vec3 n = normalize(v_normal);
    vec3 view = normalize(-v_position);
    if (dot(n, view) < 0.0) n = -n;
    vec3 albedo = texture(tex, v_uv).rgb;  // rows were uploaded bottom-up, as OBJ texture coordinates count
    float diffuse = max(dot(n, light_dir), 0.0);
    float spec = specular * pow(max(dot(n, normalize(light_dir + view)), 0.0), shininess);
    vec3 c = albedo * (ambient + (1.0 - ambient) * diffuse * light_colour) + spec * light_colour;
    f_colour = vec4(clamp(c, 0.0, 1.0), 1.0);
}
"""


@dataclass(frozen=True)
class Light:
    """One directional light in camera coordinates (OpenCV axes), plus ambient and a specular lobe."""

    direction: tuple[float, float, float] = (0.3, -0.6, -0.7)  # towards the light, from the surface
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.35
    specular: float = 0.15
    shininess: float = 24.0


def opengl_projection(k: np.ndarray, width: int, height: int, near: float, far: float) -> np.ndarray:
    """OpenGL clip matrix (4, 4) of pixel intrinsics K for a W x H image with continuous pixel coordinates."""
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    return np.array(
        [
            [2 * fx / width, 0.0, 1 - 2 * cx / width, 0.0],
            [0.0, 2 * fy / height, 2 * cy / height - 1, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


def opengl_view(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """OpenGL view matrix (4, 4) of an OpenCV world-to-camera pose: flip the camera's y and z axes."""
    view = np.eye(4)
    view[:3, :3], view[:3, 3] = rotation, translation
    return np.diag([1.0, -1.0, -1.0, 1.0]) @ view


def egl_context():
    """A standalone moderngl context on EGL with depth testing on, or a RuntimeError that says what to install."""
    import moderngl

    try:
        ctx = moderngl.create_context(standalone=True, backend="egl")
    except Exception as exc:  # moderngl raises bare Exceptions from the EGL loader
        raise RuntimeError(
            f"no headless OpenGL (EGL) context: {exc}. Install Mesa's EGL driver "
            "(Debian: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri; or `make system-deps`)"
        ) from exc
    ctx.enable(moderngl.DEPTH_TEST)
    return ctx


def upload_texture(ctx, image: np.ndarray):
    """An RGB uint8 image as a mipmapped, repeating texture; rows uploaded bottom-up, as OBJ uvs count them."""
    import moderngl

    h, w = image.shape[:2]
    texture = ctx.texture((w, h), 3, np.ascontiguousarray(image[::-1]).tobytes())
    texture.build_mipmaps()
    texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
    texture.repeat_x = texture.repeat_y = True
    return texture


class Renderer:
    """Renders `Mesh`es headlessly. One per process: an EGL context is not shared across fork."""

    def __init__(self, samples: int = 4) -> None:
        self.ctx = egl_context()
        self.program = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        self.samples = samples
        self._targets: dict[tuple[int, int], tuple] = {}
        self._meshes: dict[str, list] = {}

    def _target(self, width: int, height: int):
        key = (width, height)
        if key not in self._targets:
            ms = self.ctx.framebuffer(
                color_attachments=[self.ctx.renderbuffer((width, height), 4, samples=self.samples)],
                depth_attachment=self.ctx.depth_renderbuffer((width, height), samples=self.samples),
            )
            resolved = self.ctx.framebuffer(color_attachments=[self.ctx.renderbuffer((width, height), 4)])
            self._targets[key] = (ms, resolved)
        return self._targets[key]

    def upload(self, mesh: Mesh) -> None:
        """Sends a mesh's buffers and textures to the context once; later renders of the same name reuse them."""
        if mesh.name in self._meshes:
            return
        parts = []
        for part in mesh.parts:
            data = np.concatenate([part.vertices, part.normals, part.uvs], axis=1).astype("f4")
            vbo = self.ctx.buffer(data.tobytes())
            ibo = self.ctx.buffer(part.faces.astype("u4").tobytes())
            vao = self.ctx.vertex_array(self.program, [(vbo, *VERTEX_LAYOUT)], index_buffer=ibo)
            parts.append((vao, upload_texture(self.ctx, part.texture), (vbo, ibo)))
        self._meshes[mesh.name] = parts

    def release(self, name: str) -> None:
        """Frees a mesh's GPU objects (a worker keeps only the meshes it is rendering)."""
        for vao, texture, buffers in self._meshes.pop(name, []):
            vao.release()
            texture.release()
            for b in buffers:
                b.release()

    def render(
        self,
        mesh: Mesh,
        k: np.ndarray,
        rotation: np.ndarray,
        translation: np.ndarray,
        width: int,
        height: int,
        object_to_world: np.ndarray | None = None,
        light: Light = Light(),
    ) -> tuple[np.ndarray, np.ndarray]:
        """Renders `mesh` placed by `object_to_world` (4, 4; identity if None) with OpenCV camera K, R, t.

        Returns (colour (H, W, 3) float32 premultiplied by coverage, coverage (H, W) float32 in [0, 1]).
        """
        self.upload(mesh)
        model = np.eye(4) if object_to_world is None else object_to_world
        model_view = opengl_view(rotation, translation) @ model
        # Near/far from the object's extent: the mesh fits a unit sphere in its own frame.
        scale = np.cbrt(abs(np.linalg.det(model[:3, :3])))
        depth = -(model_view @ np.array([0.0, 0.0, 0.0, 1.0]))[2]
        near, far = max(depth - 2.0 * scale, 1e-3 * depth), depth + 2.0 * scale
        mvp = opengl_projection(k, width, height, near, far) @ model_view
        self.program["mvp"].write(mvp.T.astype("f4").tobytes())
        self.program["model_view"].write(model_view.T.astype("f4").tobytes())
        d = np.array(light.direction, dtype=np.float64) * np.array([1.0, -1.0, -1.0])  # OpenCV -> OpenGL eye axes
        self.program["light_dir"].value = tuple((d / np.linalg.norm(d)).tolist())
        self.program["light_colour"].value = tuple(light.colour)
        self.program["ambient"].value = light.ambient
        self.program["specular"].value = light.specular
        self.program["shininess"].value = light.shininess
        ms, resolved = self._target(width, height)
        ms.use()
        ms.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        for vao, texture, _ in self._meshes[mesh.name]:
            texture.use(0)
            vao.render()
        self.ctx.copy_framebuffer(resolved, ms)
        rgba = np.frombuffer(resolved.read(components=4), dtype=np.uint8).reshape(height, width, 4)[::-1]
        rgba = rgba.astype(np.float32) / 255.0
        return rgba[..., :3], rgba[..., 3]
