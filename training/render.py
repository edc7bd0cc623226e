"""Headless OpenGL renderer (moderngl + EGL on Mesa): RGB, metric depth and instance ids at once.

Meshes are given in the object frame (mm); poses map object to OpenCV camera coordinates
(x right, y down, z forward). The projection matrix takes OpenCV camera coordinates directly (no
axis flip); because that mirrors the handedness, face culling is off. Rows read back from the
framebuffer are already in image order (row 0 = top, v = 0).

Two shadings, picked by the light passed to ``Renderer.render``: ``Light`` is Blinn-Phong on the
sRGB colours (what the shipped models were trained on; unchanged), ``PbrLight`` is physically
based (Cook-Torrance GGX, a key and a fill light, the key's shadow map, image-based ambient from
an equirectangular environment; linear space, sRGB written). Both share the vertex stage, so
depth and instance ids are the same whichever shades.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache

import numpy as np

from service.eval.ply import PlyMesh

# what every fragment program reads from the vertex shader and writes (colour; depth and id)
_FRAG_IO = """
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_color;
in vec2 v_uv;
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec2 f_info;
"""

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

_FRAG = (
    """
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
"""
    + _FRAG_IO
    + """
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
)

# shading="pbr": Cook-Torrance (GGX distribution, Smith-Schlick-GGX geometry, Schlick Fresnel)
# for a key and a fill light, image-based ambient from an equirectangular environment (diffuse:
# its cosine-convolved irradiance along the normal; specular: its mip chain along the reflection
# vector, the level growing with roughness, weighted by a split-sum Fresnel approximation) and a
# PCF-filtered shadow map of the key light. Linear space inside, sRGB written.
_FRAG_PBR = (
    """
#version 330
const float PI = 3.14159265;
uniform vec3 key_dir;
uniform vec3 key_radiance;
uniform vec3 fill_dir;
uniform vec3 fill_radiance;
uniform float env_intensity;
uniform mat3 env_rot;
uniform float env_max_lod;
uniform float roughness;
uniform float metallic;
uniform vec3 color_gain;
uniform vec3 color_offset;
uniform float tex_mix;
uniform float inst_id;
uniform float shadow_on;
uniform float shadow_offset;
uniform float shadow_bias;
uniform float shadow_texel;
uniform mat4 shadow_VP;
uniform sampler2D tex;
uniform sampler2D env_spec;
uniform sampler2D env_diff;
uniform sampler2DShadow shadow_map;
"""
    + _FRAG_IO
    + """

vec3 to_linear(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    return mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(0.04045, c));
}

vec3 to_srgb(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    return mix(c * 12.92, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, c));
}

vec2 equirect(vec3 d) {
    vec3 e = normalize(env_rot * d);
    return vec2(atan(e.y, e.x) / (2.0 * PI) + 0.5, acos(clamp(e.z, -1.0, 1.0)) / PI);
}

float d_ggx(float n_h, float a) {
    float a2 = a * a;
    float d = n_h * n_h * (a2 - 1.0) + 1.0;
    return a2 / (PI * d * d);
}

float g_schlick(float x, float k) {
    return x / (x * (1.0 - k) + k);
}

vec3 f_schlick(float cos_t, vec3 f0) {
    return f0 + (1.0 - f0) * pow(1.0 - cos_t, 5.0);
}

// Karis' analytic fit of the split-sum environment BRDF: (scale, bias) of F0
vec2 env_brdf(float n_v, float rough) {
    vec4 r = rough * vec4(-1.0, -0.0275, -0.572, 0.022) + vec4(1.0, 0.0425, 1.04, -0.04);
    float a004 = min(r.x * r.x, exp2(-9.28 * n_v)) * r.x + r.y;
    return vec2(-1.04, 1.04) * a004 + r.zw;
}

// radiance scaled by pi: a white Lambertian surface facing a light of radiance 1 is 1.0
vec3 direct(vec3 n, vec3 v, vec3 l, vec3 radiance, vec3 albedo, vec3 f0, float rough) {
    float n_l = dot(n, l);
    if (n_l <= 0.0) return vec3(0.0);
    vec3 h = normalize(l + v);
    float n_v = max(dot(n, v), 1e-4);
    float k = (rough + 1.0) * (rough + 1.0) / 8.0;
    vec3 f = f_schlick(max(dot(v, h), 0.0), f0);
    float dg = d_ggx(max(dot(n, h), 0.0), rough * rough) * g_schlick(n_v, k) * g_schlick(n_l, k);
    vec3 spec = f * dg / (4.0 * n_v * n_l + 1e-4);
    vec3 kd = (1.0 - f) * (1.0 - metallic);
    return (kd * albedo + PI * spec) * radiance * n_l;
}

float key_visibility(vec3 p, vec3 n) {
    if (shadow_on < 0.5) return 1.0;
    vec4 q = shadow_VP * vec4(p + n * shadow_offset, 1.0);
    vec3 c = q.xyz * 0.5 + 0.5;
    if (any(lessThan(c.xy, vec2(0.0))) || any(greaterThan(c.xy, vec2(1.0)))) return 1.0;
    float ref = min(c.z - shadow_bias, 1.0);
    float lit = 0.0;
    for (int i = -1; i <= 1; i++)
        for (int j = -1; j <= 1; j++)
            lit += texture(shadow_map, vec3(c.xy + vec2(i, j) * shadow_texel, ref));
    return lit / 9.0;
}

void main() {
    vec3 n = normalize(v_normal);
    vec3 v = normalize(-v_pos);
    if (dot(n, v) < 0.0) n = -n;
    vec3 base = mix(v_color, texture(tex, v_uv).rgb, tex_mix) * color_gain + color_offset;
    vec3 albedo = to_linear(base);
    float rough = clamp(roughness, 0.05, 1.0);
    vec3 f0 = mix(vec3(0.04), albedo, metallic);
    vec3 c = key_visibility(v_pos, n) * direct(n, v, -key_dir, key_radiance, albedo, f0, rough);
    c += direct(n, v, -fill_dir, fill_radiance, albedo, f0, rough);
    float n_v = max(dot(n, v), 1e-4);
    vec3 fr = f0 + (max(vec3(1.0 - rough), f0) - f0) * pow(1.0 - n_v, 5.0);
    vec3 irr = textureLod(env_diff, equirect(n), 0.0).rgb;
    vec3 pre = textureLod(env_spec, equirect(reflect(-v, n)), rough * env_max_lod).rgb;
    vec2 ab = env_brdf(n_v, rough);
    c += env_intensity * ((1.0 - fr) * (1.0 - metallic) * albedo * irr + pre * (f0 * ab.x + ab.y));
    f_color = vec4(to_srgb(c), 1.0);
    f_info = vec2(v_pos.z, inst_id);
}
"""
)

# depth-only pass from the key light (orthographic), for the PBR mode's shadow map
_VERT_SHADOW = """
#version 330
uniform mat4 LVP;
uniform mat4 MV;
in vec3 in_pos;
void main() {
    gl_Position = LVP * (MV * vec4(in_pos, 1.0));
}
"""

_FRAG_SHADOW = """
#version 330
void main() {
}
"""

# OpenCV camera axes (y down) -> environment axes (z up): the default environment orientation
ENV_FROM_CAM = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
SHADOW_SIZE = 1024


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


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """sRGB-encoded values 0..1 (or uint8) -> linear float32."""
    c = np.asarray(rgb, np.float32)
    if np.asarray(rgb).dtype == np.uint8:
        c = c / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def equirect_directions(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions [H*W,3] (z up) of an equirectangular map's texel centres and their solid
    angles [H*W]; row 0 looks up, u = atan2(y, x) / 2 pi + 1/2 (the PBR shader's mapping)."""
    phi = ((np.arange(width) + 0.5) / width - 0.5) * 2 * np.pi
    theta = (np.arange(height) + 0.5) / height * np.pi
    T, Ph = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(T) * np.cos(Ph), np.sin(T) * np.sin(Ph), np.cos(T)], -1)
    omega = np.sin(T) * (2 * np.pi / width) * (np.pi / height)
    return d.reshape(-1, 3), omega.reshape(-1)


@cache
def _irradiance_weights(w: int, h: int, width: int, height: int) -> np.ndarray:
    """float32 [height*width, h*w]: max(n . l, 0) dl / pi from a w x h map to a width x height
    one (equirectangular both)."""
    d_in, omega = equirect_directions(w, h)
    d_out, _ = equirect_directions(width, height)
    return (np.maximum(d_out @ d_in.T, 0.0) * omega / np.pi).astype(np.float32)


def irradiance_map(env_linear: np.ndarray, width: int = 32, height: int = 16) -> np.ndarray:
    """Cosine-weighted mean radiance E(n) / pi of a linear equirectangular map [h,w,3], as an
    equirectangular float32 [height,width,3] indexed by the normal n (diffuse ambient)."""
    h, w = env_linear.shape[:2]
    e = _irradiance_weights(w, h, width, height) @ env_linear.reshape(-1, 3).astype(np.float32)
    return e.reshape(height, width, 3)


@dataclass
class Light:
    """Directional light in the camera frame, Phong terms."""

    direction_cam: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.3, 1.0]))
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.4
    specular: float = 0.2
    shininess: float = 16.0


@dataclass
class PbrLight:
    """Lighting of shading="pbr" (passing one to ``Renderer.render`` selects it), camera frame.

    Key and fill: directional lights (``*_dir_cam``: the direction the light travels) of colour x
    intensity (1 = a white Lambertian surface facing it reaches 1.0); the key casts shadows
    (``shadows``). Ambient: ``env_rgb``, a uint8 [h,w,3] sRGB equirectangular environment (row 0
    up; None: uniform white) times ``env_intensity``, oriented by ``env_from_cam`` (camera
    directions -> environment axes, z up)."""

    key_dir_cam: np.ndarray = field(default_factory=lambda: np.array([0.3, 0.6, 1.0]))
    key_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    key_intensity: float = 2.0
    fill_dir_cam: np.ndarray = field(default_factory=lambda: np.array([-0.5, 0.2, 1.0]))
    fill_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    fill_intensity: float = 0.4
    env_rgb: np.ndarray | None = None
    env_intensity: float = 0.5
    env_from_cam: np.ndarray = field(default_factory=lambda: ENV_FROM_CAM.copy())
    shadows: bool = True


@dataclass
class Draw:
    """One mesh instance to draw: mesh key, pose (object -> camera, metres), id, colour jitter;
    ``roughness`` (0.05..1), ``metallic`` (0..1) and ``casts_shadow`` are used by shading="pbr"
    only."""

    mesh_key: str
    R_cam_from_obj: np.ndarray
    t_cam_from_obj_m: np.ndarray
    inst_id: int
    color_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    color_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    texture_key: str | None = None
    scale: float = 0.001  # mesh units -> metres
    roughness: float = 0.5
    metallic: float = 0.0
    casts_shadow: bool = True


def shadow_projection(
    light_dir_cam: np.ndarray, pts_cam: np.ndarray, margin: float = 0.02
) -> tuple[np.ndarray, float, float]:
    """Orthographic light view-projection fitted around ``pts_cam`` (casters' points, metres,
    camera frame) looking along ``light_dir_cam``: (float32 [4,4] camera -> light clip, square
    extent (m), depth range (m)). Receivers beyond the far plane clamp to it (they lie behind
    every caster, so they are in shadow wherever a caster covers them)."""
    z_axis = np.asarray(light_dir_cam, np.float64)
    z_axis = z_axis / (np.linalg.norm(z_axis) + 1e-12)
    helper = np.array([1.0, 0, 0]) if abs(z_axis[0]) < 0.9 else np.array([0, 1.0, 0])
    x_axis = np.cross(helper, z_axis)
    x_axis /= np.linalg.norm(x_axis)
    B = np.stack([x_axis, np.cross(z_axis, x_axis), z_axis])
    q = np.asarray(pts_cam, np.float64) @ B.T
    lo, hi = q.min(0), q.max(0)
    centre = (lo + hi) / 2
    extent = float((hi[:2] - lo[:2]).max()) + 2 * margin
    z0, z1 = lo[2] - margin, hi[2] + margin
    ortho = np.eye(4)
    ortho[0, 0] = ortho[1, 1] = 2.0 / extent
    ortho[:2, 3] = -2.0 * centre[:2] / extent
    ortho[2, 2] = 2.0 / (z1 - z0)
    ortho[2, 3] = -(z1 + z0) / (z1 - z0)
    V = np.eye(4)
    V[:3, :3] = B
    return (ortho @ V).astype(np.float32), extent, float(z1 - z0)


def _box_corners(pts: np.ndarray) -> np.ndarray:
    """The 8 corners [8,3] of the axis-aligned box around pts."""
    lo, hi = np.min(pts, 0), np.max(pts, 0)
    return np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)], np.float64)


def _model_view(d: Draw) -> np.ndarray:
    """float32 [4,4] mesh units -> camera metres of a draw."""
    MV = np.eye(4, dtype=np.float32)
    MV[:3, :3] = np.asarray(d.R_cam_from_obj, np.float32) * d.scale
    MV[:3, 3] = np.asarray(d.t_cam_from_obj_m, np.float32).reshape(3)
    return MV


def _mat(m: np.ndarray) -> bytes:
    """A row-major numpy matrix as GLSL's column-major float32 bytes."""
    return np.ascontiguousarray(np.asarray(m, np.float32).T).tobytes()


class Renderer:
    """Offscreen renderer of a fixed image size; meshes and textures are uploaded once by key.

    Two shadings share the vertex stage (so depth and instance ids are the same): Phong (pass a
    ``Light``) and physically based (pass a ``PbrLight``; its programs, shadow map and
    environment textures are made on first use)."""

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
        self.far = far
        self.vaos: dict[str, object] = {}
        self.textures: dict[str, object] = {}
        # per mesh: (vertex buffer, index buffer, bounding-box corners in mesh units)
        self.buffers: dict[str, tuple[object, object, np.ndarray]] = {}
        self.pbr: dict[str, object] | None = None
        self.pbr_vaos: dict[tuple[str, str], object] = {}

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
            for k in [k for k in self.pbr_vaos if k[1] == key]:
                self.pbr_vaos.pop(k).release()
            vbo = self.ctx.buffer(data.tobytes())
            ibo = self.ctx.buffer(faces.astype("i4").tobytes())
            self.vaos[key] = self.ctx.vertex_array(
                self.prog, [(vbo, "3f 3f 3f 2f", "in_pos", "in_normal", "in_color", "in_uv")], ibo
            )
        self.buffers[key] = (vbo, ibo, _box_corners(pts))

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
        self, draws: list[Draw], light: Light | PbrLight, need_color: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render the draws, Phong-shaded under a ``Light``, physically based under a
        ``PbrLight`` (depth and ids do not depend on it; without colour it is not computed).

        Returns (rgb uint8 [H,W,3] (black where nothing), depth_m float32 [H,W] camera z in metres
        (0 where nothing), inst int32 [H,W] (0 where nothing, else Draw.inst_id)).
        """
        if isinstance(light, PbrLight):
            if need_color:
                return self._render_pbr(draws, light)
            light = Light()
        return self._render_phong(draws, light, need_color)

    def _render_phong(
        self, draws: list[Draw], light: Light, need_color: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
                self.prog["MV"].write(_mat(_model_view(d)))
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

    def _pbr_init(self) -> dict[str, object]:
        """The PBR and shadow programs and the shadow map (made once, on first use)."""
        import moderngl

        if self.pbr is None:
            with self.ctx:
                prog = self.ctx.program(vertex_shader=_VERT, fragment_shader=_FRAG_PBR)
                for name, unit in (("tex", 0), ("env_spec", 1), ("env_diff", 2), ("shadow_map", 3)):
                    if name in prog:
                        prog[name].value = unit
                shadow_tex = self.ctx.depth_texture((SHADOW_SIZE, SHADOW_SIZE))
                shadow_tex.compare_func = "<="
                shadow_tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
                shadow_tex.repeat_x = shadow_tex.repeat_y = False
                self.pbr = {
                    "prog": prog,
                    "shadow_prog": self.ctx.program(
                        vertex_shader=_VERT_SHADOW, fragment_shader=_FRAG_SHADOW
                    ),
                    "shadow_tex": shadow_tex,
                    "shadow_fbo": self.ctx.framebuffer(depth_attachment=shadow_tex),
                    "env_spec": None,
                    "env_diff": None,
                }
        return self.pbr

    def _pbr_vao(self, kind: str, key: str) -> object:
        """The vertex array of mesh ``key`` for the "pbr" or the "shadow" program."""
        if (kind, key) not in self.pbr_vaos:
            vbo, ibo, _ = self.buffers[key]
            prog = self.pbr["prog" if kind == "pbr" else "shadow_prog"]
            if kind == "pbr":
                content = [(vbo, "3f 3f 3f 2f", "in_pos", "in_normal", "in_color", "in_uv")]
            else:
                content = [(vbo, "3f 8x4", "in_pos")]
            self.pbr_vaos[kind, key] = self.ctx.vertex_array(prog, content, ibo)
        return self.pbr_vaos[kind, key]

    def _upload_env(self, env_rgb: np.ndarray | None) -> float:
        """Upload the environment (linear, mipmapped) and its irradiance; returns the top mip
        level the specular lookup uses (roughness 1)."""
        env = np.ones((4, 8, 3), np.float32) if env_rgb is None else srgb_to_linear(env_rgb)
        h, w = env.shape[:2]
        with self.ctx:
            for name, img in (("env_spec", env), ("env_diff", irradiance_map(env))):
                if self.pbr[name] is not None:
                    self.pbr[name].release()
                rgba = np.dstack([img, np.ones(img.shape[:2], np.float32)]).astype("f4")
                tex = self.ctx.texture(img.shape[1::-1], 4, rgba.tobytes(), dtype="f4")
                if name == "env_spec":
                    tex.build_mipmaps()
                tex.repeat_x, tex.repeat_y = True, False
                self.pbr[name] = tex
        return max(float(np.floor(np.log2(max(w, h)))) - 1.0, 0.0)

    def _shadow_pass(self, draws: list[Draw], key_dir: np.ndarray) -> dict[str, object] | None:
        """Render the shadow casters' depth from the key light; the main pass's uniforms, or
        None when nothing casts a shadow."""
        import moderngl

        casters, corners = [], []
        for d in draws:
            c = self.buffers[d.mesh_key][2] @ (np.asarray(d.R_cam_from_obj) * d.scale).T
            c = c + np.asarray(d.t_cam_from_obj_m).reshape(3)
            # a mesh reaching past the far plane is not part of the scene's extent (not drawn)
            if d.casts_shadow and c[:, 2].max() < self.far:
                casters.append(d)
                corners.append(c)
        if not casters:
            return None
        VP, extent, depth_range = shadow_projection(key_dir, np.concatenate(corners))
        prog = self.pbr["shadow_prog"]
        with self.ctx:
            self.pbr["shadow_fbo"].use()
            self.ctx.enable(moderngl.DEPTH_TEST)
            self.ctx.disable(moderngl.CULL_FACE)
            self.pbr["shadow_fbo"].clear(depth=1.0)
            prog["LVP"].write(_mat(VP))
            for d in casters:
                prog["MV"].write(_mat(_model_view(d)))
                self._pbr_vao("shadow", d.mesh_key).render(moderngl.TRIANGLES)
        texel_m = extent / SHADOW_SIZE
        return {
            "shadow_on": 1.0,
            "shadow_VP": VP,
            "shadow_offset": 1.5 * texel_m,
            "shadow_bias": 1.0 * texel_m / depth_range,
            "shadow_texel": 1.0 / SHADOW_SIZE,
        }

    def _render_pbr(
        self, draws: list[Draw], light: PbrLight
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        import moderngl

        H, W = self.height, self.width
        pbr = self._pbr_init()
        prog = pbr["prog"]
        key_dir = np.asarray(light.key_dir_cam, np.float64)
        key_dir = key_dir / (np.linalg.norm(key_dir) + 1e-12)
        fill_dir = np.asarray(light.fill_dir_cam, np.float64)
        fill_dir = fill_dir / (np.linalg.norm(fill_dir) + 1e-12)
        shadow = self._shadow_pass(draws, key_dir) if light.shadows else None
        uniforms = {
            "key_dir": key_dir,
            "key_radiance": np.asarray(light.key_color) * light.key_intensity,
            "fill_dir": fill_dir,
            "fill_radiance": np.asarray(light.fill_color) * light.fill_intensity,
            "env_intensity": light.env_intensity,
            "env_rot": np.asarray(light.env_from_cam),
            "env_max_lod": self._upload_env(light.env_rgb),
            **(shadow or {"shadow_on": 0.0}),
        }
        with self.ctx:
            self.fbo.use()
            self.ctx.enable(moderngl.DEPTH_TEST)
            self.ctx.disable(moderngl.CULL_FACE)
            self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            prog["P"].write(_mat(self.P))
            for name, value in uniforms.items():
                if name not in prog:  # optimised away
                    continue
                if np.ndim(value) == 2:
                    prog[name].write(_mat(value))
                elif np.ndim(value):
                    prog[name].value = tuple(float(x) for x in value)
                else:
                    prog[name].value = float(value)
            pbr["env_spec"].use(1)
            pbr["env_diff"].use(2)
            pbr["shadow_tex"].use(3)
            for d in draws:
                prog["MV"].write(_mat(_model_view(d)))
                prog["color_gain"].value = tuple(float(x) for x in d.color_gain)
                prog["color_offset"].value = tuple(float(x) for x in d.color_offset)
                prog["inst_id"].value = float(d.inst_id)
                prog["roughness"].value = float(d.roughness)
                prog["metallic"].value = float(d.metallic)
                tex = self.textures.get(d.texture_key) if d.texture_key else None
                prog["tex_mix"].value = 1.0 if tex is not None else 0.0
                (tex or self.white).use(0)
                self._pbr_vao("pbr", d.mesh_key).render(moderngl.TRIANGLES)
            info = np.frombuffer(self.info_tex.read(), np.float32).reshape(H, W, 2)
            rgb = np.frombuffer(self.color_tex.read(), np.uint8).reshape(H, W, 4)[..., :3]
        depth_m = info[..., 0].copy()
        inst = np.rint(info[..., 1]).astype(np.int32)
        return rgb.copy(), depth_m, inst
