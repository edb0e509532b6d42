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

Speed note: pyrender keys its shader cache by the current context object,
but on OSMesa PyOpenGL hands out a new pointer object per call, so the key
never matches: every frame recompiled its shaders and the cache grew without
bound. Each context here gets its own cache keyed by shaders and defines only.
"""

from __future__ import annotations

import os
from collections import OrderedDict

import numpy as np
import pyrender
import pyrender.renderer as _pyrender_renderer
from OpenGL import GL
from pyrender.shader_program import ShaderProgram, ShaderProgramCache

from pvnet_data.errors import PvnetDataError
from pvnet_data.generation.renderer import RenderResult
from pvnet_data.geometry import camera_pose_gl_in_obj, make_T

_INSTALL_HINT = {
    "osmesa": "OSMesa needs Mesa's software renderer: apt-get install libosmesa6 libgl1-mesa-dri, "
              "and PyOpenGL>=3.1.5.",
    "egl": "EGL needs libEGL and a driver: an NVIDIA driver for a GPU, or apt-get install libegl1 "
           "libegl-mesa0 libgl1-mesa-dri for Mesa; EGL_DEVICE_ID picks the GPU.",
}


def _single_sample_storage(target, samples, internalformat, width, height):
    GL.glRenderbufferStorageMultisample(target, 0, internalformat, width, height)


_pyrender_renderer.glRenderbufferStorageMultisample = _single_sample_storage


class _ProgramCache(ShaderProgramCache):
    """A shader cache for one context, keyed by shader files and defines."""

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        defines = dict(defines or {})
        key = (vertex_shader, fragment_shader, geometry_shader, tuple(sorted(defines.items())))
        program = self._program_cache.get(key)
        if program is None:
            path = lambda name: os.path.join(self.shader_dir, name) if name else None  # noqa: E731
            program = ShaderProgram(vertex_shader=path(vertex_shader), fragment_shader=path(fragment_shader),
                                    geometry_shader=path(geometry_shader), defines=defines)
            self._program_cache[key] = program
        return program

#: OpenGL contexts kept, one per viewport size, least recently used dropped
#: (OSMesa cannot resize a context; callers use a few fixed sizes).
_MAX_CONTEXTS = 6


class _Context:
    """One OpenGL context of a fixed viewport size, with its own scene."""

    def __init__(self, width: int, height: int, meshes: dict):
        self.size = (width, height)
        self.offscreen = pyrender.OffscreenRenderer(width, height)
        self.offscreen._renderer._program_cache = _ProgramCache()
        self.scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0, 0.0, 0.0])
        self.camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=0.01, zfar=10.0)
        self.camera_node = self.scene.add(self.camera, pose=np.eye(4))
        self.nodes: dict[int, pyrender.Node] = {}
        self.light_nodes: list[pyrender.Node] = []
        for obj_id, mesh in meshes.items():
            self.add(obj_id, mesh)

    def add(self, obj_id: int, mesh) -> None:
        node = self.scene.add(pyrender.Mesh.from_trimesh(mesh, smooth=True), name=f"obj_{obj_id}")
        node.mesh.is_visible = False
        self.nodes[obj_id] = node

    def delete(self) -> None:
        self.offscreen.delete()


class PyrenderRenderer:
    """A :class:`pvnet_data.generation.renderer.Renderer` on pyrender."""

    def __init__(self, gl: str):
        self.gl = gl
        self._meshes: dict = {}
        self._radius: dict[int, float] = {}
        self._contexts: "OrderedDict[tuple[int, int], _Context]" = OrderedDict()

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
                ctx = _Context(size[0], size[1], self._meshes)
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

        for node in ctx.light_nodes:
            ctx.scene.remove_node(node)
        ctx.light_nodes = []
        if lighting is None:
            depth = ctx.offscreen.render(ctx.scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
            return RenderResult(None, np.ascontiguousarray(depth, dtype=np.float32))
        ctx.scene.ambient_light = np.asarray(lighting.ambient, np.float64)
        for light in lighting.lights:
            position_obj = R.T @ (np.asarray(light.position_cam) - t)
            node = ctx.scene.add(pyrender.PointLight(color=np.asarray(light.color), intensity=light.intensity),
                                 pose=make_T(np.eye(3), position_obj))
            ctx.light_nodes.append(node)
        color, depth = ctx.offscreen.render(ctx.scene, flags=pyrender.RenderFlags.NONE)
        return RenderResult(np.ascontiguousarray(color[..., :3]), np.ascontiguousarray(depth, dtype=np.float32))

    def close(self) -> None:
        for ctx in self._contexts.values():
            ctx.delete()
        self._contexts.clear()


__all__ = ["PyrenderRenderer"]
