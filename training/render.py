"""Headless OpenGL renderer (moderngl + EGL on Mesa): RGB, metric depth and instance ids at once.

Meshes are given in the object frame (mm); poses map object to OpenCV camera coordinates
(x right, y down, z forward). The projection matrix takes OpenCV camera coordinates directly (no
axis flip); because that mirrors the handedness, face culling is off. Rows read back from the
framebuffer are already in image order (row 0 = top, v = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from service.eval.ply import PlyMesh

_VERT = """
#version 330
uniform mat4 P;
uniform mat4 MV;
in vec3 in_pos;
in vec3 in_normal;
in vec3 in_color;
in vec2 in_uv;
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_color;
out vec2 v_uv;
void main() {
    vec4 p = MV * vec4(in_pos, 1.0);
    v_pos = p.xyz;
    v_normal = mat3(MV) * in_normal;
    v_color = in_color;
    v_uv = in_uv;
    gl_Position = P * p;
}
"""

_FRAG = """
#version 330
uniform vec3 light_dir;
uniform vec3 light_color;
uniform float ambient;
uniform float specular;
uniform float shininess;
uniform vec3 color_gain;
uniform vec3 color_offset;
uniform float tex_mix;
uniform float inst_id;
uniform sampler2D tex;
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_color;
in vec2 v_uv;
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec2 f_info;
void main() {
    vec3 n = normalize(v_normal);
    vec3 view = normalize(-v_pos);
    if (dot(n, view) < 0.0) n = -n;
    vec3 base = mix(v_color, texture(tex, v_uv).rgb, tex_mix) * color_gain + color_offset;
    float diff = max(dot(n, -light_dir), 0.0);
    vec3 h = normalize(-light_dir + view);
    float spec = specular * pow(max(dot(n, h), 0.0), shininess);
    vec3 c = base * (ambient + (1.0 - ambient) * diff) * light_color + spec * light_color;
    f_color = vec4(clamp(c, 0.0, 1.0), 1.0);
    f_info = vec2(v_pos.z, inst_id);
}
"""


def projection_from_K(
    K: np.ndarray, width: int, height: int, near: float, far: float
) -> np.ndarray:
    """float32 [4,4] OpenGL projection that takes OpenCV camera coordinates (metres) directly."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    return np.array(
        [
            [2 * fx / width, 0, 2 * (cx + 0.5) / width - 1, 0],
            [0, 2 * fy / height, 2 * (cy + 0.5) / height - 1, 0],
            [0, 0, (far + near) / (far - near), -2 * far * near / (far - near)],
            [0, 0, 1, 0],
        ],
        np.float32,
    )


def vertex_normals(pts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of a triangle mesh, float32 [V,3] unit length."""
    tri = pts[faces].astype(np.float64)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = np.zeros((len(pts), 3), np.float64)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    return n.astype(np.float32)


@dataclass
class Light:
    """Directional light in the camera frame, Phong terms."""

    direction_cam: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.3, 1.0]))
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.4
    specular: float = 0.2
    shininess: float = 16.0


@dataclass
class Draw:
    """One mesh instance to draw: mesh key, pose (object -> camera, metres), id, colour jitter."""

    mesh_key: str
    R_cam_from_obj: np.ndarray
    t_cam_from_obj_m: np.ndarray
    inst_id: int
    color_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    color_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    texture_key: str | None = None
    scale: float = 0.001  # mesh units -> metres


class Renderer:
    """Offscreen renderer of a fixed image size; meshes and textures are uploaded once by key."""

    def __init__(
        self, width: int, height: int, K: np.ndarray, near: float = 0.05, far: float = 6.0
    ) -> None:
        import moderngl

        self.width, self.height = width, height
        self.ctx = moderngl.create_context(standalone=True, backend="egl")
        with self.ctx:
            self.prog = self.ctx.program(vertex_shader=_VERT, fragment_shader=_FRAG)
            self.color_tex = self.ctx.texture((width, height), 4)
            self.info_tex = self.ctx.texture((width, height), 2, dtype="f4")
            self.depth_rb = self.ctx.depth_renderbuffer((width, height))
            self.fbo = self.ctx.framebuffer([self.color_tex, self.info_tex], self.depth_rb)
            self.white = self.ctx.texture((1, 1), 3, data=bytes([255, 255, 255]))
        self.P = projection_from_K(K, width, height, near, far)
        self.vaos: dict[str, object] = {}
        self.textures: dict[str, object] = {}

    def add_mesh(
        self,
        key: str,
        pts: np.ndarray,
        faces: np.ndarray,
        normals: np.ndarray,
        colors: np.ndarray,
        uvs: np.ndarray | None = None,
    ) -> None:
        """Upload a mesh (pts in mesh units, faces int [F,3], normals [V,3], colors 0..1 [V,3])."""
        if uvs is None:
            uvs = np.zeros((len(pts), 2), np.float32)
        data = np.hstack([pts, normals, colors, uvs]).astype("f4")
        with self.ctx:
            if key in self.vaos:
                self.vaos[key].release()
            vbo = self.ctx.buffer(data.tobytes())
            ibo = self.ctx.buffer(faces.astype("i4").tobytes())
            self.vaos[key] = self.ctx.vertex_array(
                self.prog, [(vbo, "3f 3f 3f 2f", "in_pos", "in_normal", "in_color", "in_uv")], ibo
            )

    def add_ply_mesh(self, key: str, mesh: PlyMesh) -> None:
        """Upload a PLY mesh (mm); area-weighted normals when it has none, grey without colours."""
        pts = mesh.vertices_mm.astype(np.float32)
        if mesh.normals is not None:
            normals = mesh.normals.astype(np.float32)
        else:
            normals = vertex_normals(pts, mesh.faces)
        if mesh.colors is not None:
            colors = mesh.colors.astype(np.float32) / 255.0
        else:
            colors = np.full_like(pts, 0.7)
        self.add_mesh(key, pts, mesh.faces, normals, colors)

    def add_texture(self, key: str, image_rgb: np.ndarray) -> None:
        """Upload a uint8 [H,W,3] RGB texture."""
        h, w = image_rgb.shape[:2]
        with self.ctx:
            if key in self.textures:
                self.textures[key].release()
            tex = self.ctx.texture((w, h), 3, data=np.ascontiguousarray(image_rgb).tobytes())
            tex.build_mipmaps()
            tex.repeat_x = tex.repeat_y = True
            self.textures[key] = tex

    def render(
        self, draws: list[Draw], light: Light, need_color: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render the draws.

        Returns (rgb uint8 [H,W,3] (black where nothing), depth_m float32 [H,W] camera z in metres
        (0 where nothing), inst int32 [H,W] (0 where nothing, else Draw.inst_id)).
        """
        import moderngl

        H, W = self.height, self.width
        with self.ctx:
            self.fbo.use()
            self.ctx.enable(moderngl.DEPTH_TEST)
            self.ctx.disable(moderngl.CULL_FACE)
            self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            ld = np.asarray(light.direction_cam, np.float64)
            ld = ld / (np.linalg.norm(ld) + 1e-12)
            self.prog["P"].write(self.P.T.copy().tobytes())
            self.prog["light_dir"].value = tuple(float(x) for x in ld)
            self.prog["light_color"].value = tuple(float(x) for x in light.color)
            self.prog["ambient"].value = float(light.ambient)
            self.prog["specular"].value = float(light.specular)
            self.prog["shininess"].value = float(light.shininess)
            for d in draws:
                MV = np.eye(4, dtype=np.float32)
                MV[:3, :3] = np.asarray(d.R_cam_from_obj, np.float32) * d.scale
                MV[:3, 3] = np.asarray(d.t_cam_from_obj_m, np.float32).reshape(3)
                self.prog["MV"].write(MV.T.copy().tobytes())
                self.prog["color_gain"].value = tuple(float(x) for x in d.color_gain)
                self.prog["color_offset"].value = tuple(float(x) for x in d.color_offset)
                self.prog["inst_id"].value = float(d.inst_id)
                tex = self.textures.get(d.texture_key) if d.texture_key else None
                self.prog["tex_mix"].value = 1.0 if tex is not None else 0.0
                (tex or self.white).use(0)
                self.vaos[d.mesh_key].render(moderngl.TRIANGLES)
            info = np.frombuffer(self.info_tex.read(), np.float32).reshape(H, W, 2)
            rgb = None
            if need_color:
                rgb = np.frombuffer(self.color_tex.read(), np.uint8).reshape(H, W, 4)[..., :3]
        depth_m = info[..., 0].copy()
        inst = np.rint(info[..., 1]).astype(np.int32)
        if rgb is None:
            rgb = np.zeros((H, W, 3), np.uint8)
        return rgb.copy(), depth_m, inst
