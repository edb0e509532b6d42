"""pyrender offscreen rendering on OSMesa (CPU) or EGL (GPU).

Imported only after ``renderers._prepare_environment`` has set
``PYOPENGL_PLATFORM``. Exactness notes:

* pyrender's ``IntrinsicsCamera`` maps ``u = fx x/z + cx`` to *window*
  coordinates, where pixel column i spans [i, i+1] and is sampled at i + 0.5.
  OpenCV puts pixel i's centre at u = i, so the principal point handed to
  pyrender is (cx + 0.5, cy + 0.5); rows are flipped by pyrender on read-out.
* pyrender's framebuffer path (EGL) renders into a 4x multisampled buffer and
  resolves depth from one sample, which is not at the pixel centre. We render
  single-sampled instead (OSMesa renders single-sampled anyway), so that
  colour, depth and mask are all sampled at pixel centres, identically on
  both platforms.

Speed notes: pyrender keys its shader cache by the current context object,
but on OSMesa PyOpenGL hands out a new pointer object per call, so the key
never matches: every frame recompiled its shaders and the cache grew without
bound. Each context here gets its own cache keyed by shaders and defines only.
Light nodes are kept from one render to the next (their pose, colour and
intensity set in place) instead of being removed and added each time; pyrender
sums at most two lights per pixel here in either order, which is exact.

Shading: ``pbr`` (the default) is pyrender's own metallic-roughness fragment
shader; ``phong`` (:meth:`PyrenderRenderer.set_shading`) swaps in
:data:`PHONG_FRAGMENT_SHADER`, a Lambert diffuse plus Blinn-Phong highlight
with the same textures, vertex colours, lights and ambient, about a third of
the PBR shader's work per pixel. Both use pyrender's vertex shader, so the
silhouette and the depth are the same bit for bit; only the colours differ.
"""

from __future__ import annotations

import os
import tempfile
from collections import OrderedDict

import numpy as np
import pyrender
import pyrender.renderer as _pyrender_renderer
from OpenGL import GL
from pyrender.shader_program import ShaderProgram, ShaderProgramCache

from pvnet_data.errors import PvnetDataError
from pvnet_data.generation.renderer import RenderResult
from pvnet_data.geometry import camera_pose_gl_in_obj, make_T
from pvnet_data.spec import SHADINGS

_INSTALL_HINT = {
    "osmesa": "OSMesa needs Mesa's software renderer: apt-get install libosmesa6 libgl1-mesa-dri, "
              "and PyOpenGL>=3.1.5.",
    "egl": "EGL needs libEGL and a driver: an NVIDIA driver for a GPU, or apt-get install libegl1 "
           "libegl-mesa0 libgl1-mesa-dri for Mesa; EGL_DEVICE_ID picks the GPU.",
}


def _single_sample_storage(target, samples, internalformat, width, height):
    GL.glRenderbufferStorageMultisample(target, 0, internalformat, width, height)


_pyrender_renderer.glRenderbufferStorageMultisample = _single_sample_storage


#: The ``phong`` fragment shader: pyrender's inputs and uniforms (so that its
#: vertex shader and uniform binding serve unchanged), Lambert diffuse plus a
#: weak Blinn-Phong highlight per light, ambient times albedo, in a gamma-2 space
#: (squares and a square root instead of the sRGB curve and pow(1/2.2)).
PHONG_FRAGMENT_SHADER = """#version 330 core
struct PointLight { vec3 color; float intensity; float range; vec3 position; };
struct DirectionalLight { vec3 color; float intensity; vec3 direction; };
struct SpotLight { vec3 color; float intensity; float range; vec3 position; vec3 direction;
                   float light_angle_scale; float light_angle_offset; };
struct Material {
    vec3 emissive_factor;
#ifdef USE_METALLIC_MATERIAL
    vec4 base_color_factor;
#endif
#ifdef USE_GLOSSY_MATERIAL
    vec4 diffuse_factor;
#endif
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
#ifdef HAS_DIFFUSE_TEX
    sampler2D diffuse_texture;
#endif
};
uniform Material material;
uniform PointLight point_lights[MAX_POINT_LIGHTS];
uniform int n_point_lights;
uniform DirectionalLight directional_lights[MAX_DIRECTIONAL_LIGHTS];
uniform int n_directional_lights;
uniform vec3 cam_pos;
uniform vec3 ambient_light;
in vec3 frag_position;
#ifdef NORMAL_LOC
in vec3 frag_normal;
#endif
#ifdef TEXCOORD_0_LOC
in vec2 uv_0;
#endif
#ifdef COLOR_0_LOC
in vec4 color_multiplier;
#endif
out vec4 frag_color;
const float INV_PI = 0.3183098861837907;
const float SPECULAR = 0.04;
const float SHININESS = 32.0;

vec3 shade(vec3 n, vec3 v, vec3 l, vec3 albedo, vec3 radiance)
{
    float nl = max(dot(n, l), 0.0);
    float nh = max(dot(n, normalize(l + v)), 0.0);
    float spec = SPECULAR * (SHININESS + 8.0) * 0.125 * INV_PI * pow(nh, SHININESS);
    return nl * radiance * (albedo * ((1.0 - SPECULAR) * INV_PI) + spec);
}

void main()
{
#ifdef USE_METALLIC_MATERIAL
    vec4 base_color = material.base_color_factor;
#else
    vec4 base_color = material.diffuse_factor;
#endif
#ifdef HAS_BASE_COLOR_TEX
    vec4 tex = texture(material.base_color_texture, uv_0);
    base_color *= vec4(tex.rgb * tex.rgb, tex.a);
#endif
#ifdef HAS_DIFFUSE_TEX
    vec4 tex = texture(material.diffuse_texture, uv_0);
    base_color *= vec4(tex.rgb * tex.rgb, tex.a);
#endif
    vec3 v = normalize(cam_pos - frag_position);
#ifdef NORMAL_LOC
    vec3 n = normalize(frag_normal);
#else
    vec3 n = v;
#endif
    vec3 albedo = base_color.rgb;
    vec3 color = albedo * ambient_light;
    for (int i = 0; i < n_point_lights; i++) {
        vec3 d = point_lights[i].position - frag_position;
        float dist2 = dot(d, d);
        color += shade(n, v, d * inversesqrt(dist2), albedo,
                       point_lights[i].color * (point_lights[i].intensity / dist2));
    }
    for (int i = 0; i < n_directional_lights; i++) {
        color += shade(n, v, normalize(-directional_lights[i].direction), albedo,
                       directional_lights[i].color * directional_lights[i].intensity);
    }
    color += material.emissive_factor;
    float alpha = base_color.a;
#ifdef COLOR_0_LOC
    color *= color_multiplier.rgb;
    alpha *= color_multiplier.a;
#endif
    frag_color = clamp(vec4(sqrt(max(color, vec3(0.0))), alpha), 0.0, 1.0);
}
"""

_PHONG_NAME = "<pvnet-data phong.frag>"


class _Program(ShaderProgram):
    """A pyrender shader program whose fragment shader may be given as source."""

    def _load(self, shader_filename):
        if shader_filename != _PHONG_NAME:
            return super()._load(shader_filename)
        with tempfile.NamedTemporaryFile("w", suffix=".frag", delete=False) as f:
            f.write(PHONG_FRAGMENT_SHADER)
        try:
            return super()._load(f.name)  # pyrender's #ifdef and define substitution
        finally:
            os.unlink(f.name)


class _ProgramCache(ShaderProgramCache):
    """A shader cache for one context, keyed by shader files and defines;
    ``shading`` 'phong' replaces pyrender's PBR fragment shader."""

    shading = "pbr"

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        defines = dict(defines or {})
        if fragment_shader == "mesh.frag" and self.shading == "phong":
            fragment_shader = _PHONG_NAME
        key = (vertex_shader, fragment_shader, geometry_shader, tuple(sorted(defines.items())))
        program = self._program_cache.get(key)
        if program is None:
            path = lambda name: (name if name == _PHONG_NAME else  # noqa: E731
                                 os.path.join(self.shader_dir, name) if name else None)
            program = _Program(vertex_shader=path(vertex_shader), fragment_shader=path(fragment_shader),
                               geometry_shader=path(geometry_shader), defines=defines)
            self._program_cache[key] = program
        return program

#: OpenGL contexts kept, one per viewport size, least recently used dropped
#: (OSMesa cannot resize a context; callers use a few fixed sizes).
_MAX_CONTEXTS = 6


class _Context:
    """One OpenGL context of a fixed viewport size, with its own scene."""

    def __init__(self, width: int, height: int, meshes: dict, shading: str = "pbr"):
        self.size = (width, height)
        self.offscreen = pyrender.OffscreenRenderer(width, height)
        self.programs = self.offscreen._renderer._program_cache = _ProgramCache()
        self.programs.shading = shading
        self.scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0, 0.0, 0.0])
        self.camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=0.01, zfar=10.0)
        self.camera_node = self.scene.add(self.camera, pose=np.eye(4))
        self.nodes: dict[int, pyrender.Node] = {}
        self.light_nodes: list[pyrender.Node] = []  # in the scene, in order
        self.spare_lights: list[pyrender.Node] = []  # made earlier, out of the scene
        for obj_id, mesh in meshes.items():
            self.add(obj_id, mesh)

    def add(self, obj_id: int, mesh) -> None:
        node = self.scene.add(pyrender.Mesh.from_trimesh(mesh, smooth=True), name=f"obj_{obj_id}")
        node.mesh.is_visible = False
        self.nodes[obj_id] = node

    def set_lights(self, lights, R, t) -> None:
        """The scene's point lights: ``lights`` (camera frame) placed in the object
        frame of pose (R, t); nodes are reused, and added or removed only when
        the number of lights changes."""
        while len(self.light_nodes) > len(lights):
            node = self.light_nodes.pop()
            self.scene.remove_node(node)
            self.spare_lights.append(node)
        for k, light in enumerate(lights):
            if k == len(self.light_nodes):  # one light more than last time: a spare node, or a new one
                node = self.spare_lights.pop() if self.spare_lights else pyrender.Node(light=pyrender.PointLight())
                self.scene.add_node(node)
                self.light_nodes.append(node)
            node = self.light_nodes[k]
            node.light.color = np.asarray(light.color)
            node.light.intensity = light.intensity
            self.scene.set_pose(node, make_T(np.eye(3), R.T @ (np.asarray(light.position_cam) - t)))

    def delete(self) -> None:
        self.offscreen.delete()


class PyrenderRenderer:
    """A :class:`pvnet_data.generation.renderer.Renderer` on pyrender."""

    def __init__(self, gl: str):
        self.gl = gl
        self._meshes: dict = {}
        self._radius: dict[int, float] = {}
        self._contexts: "OrderedDict[tuple[int, int], _Context]" = OrderedDict()
        self.shading = "pbr"

    def set_shading(self, shading: str) -> None:
        """The fragment shader of colour renders: 'pbr' (pyrender's, the default)
        or 'phong' (see the module docstring); depth and silhouettes are the same."""
        if shading not in SHADINGS:
            raise PvnetDataError(f"shading: expected one of {', '.join(SHADINGS)}, got {shading!r}")
        self.shading = shading
        for ctx in self._contexts.values():
            ctx.programs.shading = shading

    def add_object(self, obj_id: int, mesh) -> None:
        self._meshes[obj_id] = mesh
        bounds = np.asarray(mesh.bounds)
        center = bounds.mean(axis=0)
        self._radius[obj_id] = float(np.linalg.norm(np.asarray(mesh.vertices) - center, axis=1).max())
        for ctx in self._contexts.values():
            ctx.add(obj_id, mesh)

    def _context(self, width: int, height: int) -> _Context:
        size = (int(width), int(height))
        ctx = self._contexts.get(size)
        if ctx is not None:
            self._contexts.move_to_end(size)
        else:
            while len(self._contexts) >= _MAX_CONTEXTS:
                self._contexts.popitem(last=False)[1].delete()
            try:
                ctx = _Context(size[0], size[1], self._meshes, self.shading)
            except Exception as exc:  # missing libraries or no device: say what to install
                raise PvnetDataError(
                    f"--gl {self.gl}: cannot create an OpenGL context ({type(exc).__name__}: {exc}). "
                    + _INSTALL_HINT[self.gl]) from None
            self._contexts[size] = ctx
        return ctx

    def render(self, obj_id, R, t, K, width, height, lighting):
        ctx = self._context(width, height)
        R = np.asarray(R, np.float64)
        t = np.asarray(t, np.float64).reshape(3)
        K = np.asarray(K, np.float64)
        cam = ctx.camera
        cam.fx, cam.fy = float(K[0, 0]), float(K[1, 1])
        cam.cx, cam.cy = float(K[0, 2]) + 0.5, float(K[1, 2]) + 0.5
        if abs(K[0, 1]) > 1e-9:
            raise ValueError("pyrender's IntrinsicsCamera has no skew; K[0, 1] must be 0")
        center = self._meshes[obj_id].bounds.mean(axis=0)
        z = float((R @ center + t)[2])
        radius = self._radius[obj_id]
        cam.znear = max(1e-3, z - 1.5 * radius)
        cam.zfar = z + 1.5 * radius + 1e-3
        ctx.scene.set_pose(ctx.camera_node, camera_pose_gl_in_obj(R, t))
        for oid, node in ctx.nodes.items():
            node.mesh.is_visible = oid == obj_id

        if lighting is None:
            depth = ctx.offscreen.render(ctx.scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
            return RenderResult(None, np.ascontiguousarray(depth, dtype=np.float32))
        ctx.scene.ambient_light = np.asarray(lighting.ambient, np.float64)
        ctx.set_lights(lighting.lights, R, t)
        color, depth = ctx.offscreen.render(ctx.scene, flags=pyrender.RenderFlags.NONE)
        return RenderResult(np.ascontiguousarray(color[..., :3]), np.ascontiguousarray(depth, dtype=np.float32))

    def close(self) -> None:
        for ctx in self._contexts.values():
            ctx.delete()
        self._contexts.clear()


__all__ = ["PHONG_FRAGMENT_SHADER", "SHADINGS", "PyrenderRenderer"]
