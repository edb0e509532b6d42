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
  both platforms: :func:`renderers.pyrender_adapter.adapt`, applied to each
  context as it is made.

Speed notes: each context gets its own shader cache keyed by shaders and
defines (pyrender's never hits on OSMesa; see :mod:`renderers.pyrender_adapter`).
Light nodes are kept from one render to the next (their pose, colour and
intensity set in place) instead of being removed and added each time; pyrender
sums at most two lights per pixel here in either order, which is exact.

What it translates: the render values of :mod:`pvnet_data.generation.renderer`
into pyrender's terms, computing none of them again: a
:class:`~pvnet_data.generation.renderer.Camera` (K, its depth range) into the
``IntrinsicsCamera`` (:func:`renderers.pyrender_scene.set_intrinsics`), the
object lamps into point light nodes, a material's
:class:`~pvnet_data.generation.materials.Factors` into the primitives' factors.

Shading: ``pbr`` (the default) is pyrender's own metallic-roughness fragment
shader; ``phong`` (``PyrenderRenderer(gl, "phong")``) swaps in
``shaders/phong.frag`` (:data:`renderers.pyrender_adapter.PHONG_SHADER`), a
Lambert diffuse plus Blinn-Phong highlight with the same textures, vertex
colours, lights and ambient, about a third of the PBR shader's work per pixel.
Both use pyrender's vertex shader, so the silhouette and the depth are the
same bit for bit; only the colours differ.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import pyrender

from pvnet_data.errors import PvnetDataError
from pvnet_data.generation.materials import Factors, apply_material
from pvnet_data.generation.renderer import Camera, ObjectExtent, RenderResult, object_lamps
from pvnet_data.geometry import camera_pose_gl_in_obj, make_T
from pvnet_data.spec import SHADINGS

from .colour import srgb_to_linear
from .pyrender_adapter import adapt
from .pyrender_scene import SceneGLContext, set_intrinsics

_INSTALL_HINT = {
    "osmesa": "OSMesa needs Mesa's software renderer: apt-get install libosmesa6 libgl1-mesa-dri, "
              "and PyOpenGL>=3.1.5.",
    "egl": "EGL needs libEGL and a driver: an NVIDIA driver for a GPU, or apt-get install libegl1 "
           "libegl-mesa0 libgl1-mesa-dri for Mesa; EGL_DEVICE_ID picks the GPU.",
}


#: OpenGL contexts kept, one per viewport size, least recently used dropped
#: (OSMesa cannot resize a context; callers use a few fixed sizes).
_MAX_CONTEXTS = 6


class _Context:
    """One OpenGL context of a fixed viewport size, with its own scene."""

    def __init__(self, width: int, height: int, meshes: dict, shading: str = "pbr"):
        self.offscreen = pyrender.OffscreenRenderer(width, height)
        adapt(self.offscreen, shading)  # single-sampled framebuffers, our shader cache and shading
        self.scene = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=[0.0, 0.0, 0.0])
        self.camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, znear=0.01, zfar=10.0)
        self.camera_node = self.scene.add(self.camera, pose=np.eye(4))
        self.nodes: dict[int, pyrender.Node] = {}
        self.materials: dict[int, list] = {}  # obj_id -> [(pyrender material, its own Factors)]
        self.light_nodes: list[pyrender.Node] = []  # in the scene, in order
        self.spare_lights: list[pyrender.Node] = []  # made earlier, out of the scene
        for obj_id, mesh in meshes.items():
            self.add(obj_id, mesh)

    def add(self, obj_id: int, mesh) -> None:
        old = self.nodes.get(obj_id)
        if old is not None:  # added again (a worker's parts share one renderer): the new mesh replaces it
            self.scene.remove_node(old)
        node = self.scene.add(pyrender.Mesh.from_trimesh(mesh, smooth=True), name=f"obj_{obj_id}")
        node.mesh.is_visible = False
        self.nodes[obj_id] = node
        self.materials[obj_id] = [(p.material, Factors.of(p.material)) for p in node.mesh.primitives
                                  if isinstance(p.material, pyrender.MetallicRoughnessMaterial)]

    def set_material(self, obj_id: int, material) -> None:
        """Object ``obj_id``'s material for the next render: its own in
        ``material`` (a :class:`~pvnet_data.generation.materials.Material`), or
        its own when None. pyrender sends the factors to the shader at each
        draw, so nothing is uploaded."""
        for m, own in self.materials[obj_id]:
            f = apply_material(material, own)
            m.baseColorFactor, m.roughnessFactor, m.metallicFactor = f.base_color, f.roughness, f.metallic

    def set_lights(self, lamps) -> None:
        """The scene's point lights, ``lamps`` (:class:`~pvnet_data.generation.renderer.ObjectLamp`:
        the object's frame); nodes are reused, and added or removed only when
        the number of lights changes."""
        while len(self.light_nodes) > len(lamps):
            node = self.light_nodes.pop()
            self.scene.remove_node(node)
            self.spare_lights.append(node)
        for k, lamp in enumerate(lamps):
            if k == len(self.light_nodes):  # one light more than last time: a spare node, or a new one
                node = self.spare_lights.pop() if self.spare_lights else pyrender.Node(light=pyrender.PointLight())
                self.scene.add_node(node)
                self.light_nodes.append(node)
            node = self.light_nodes[k]
            node.light.color = lamp.color
            node.light.intensity = lamp.intensity
            self.scene.set_pose(node, make_T(np.eye(3), lamp.position))

    def delete(self) -> None:
        self.offscreen.delete()


class PyrenderRenderer:
    """A :class:`pvnet_data.generation.renderer.Renderer` on pyrender."""

    def __init__(self, gl: str, shading: str = "pbr"):
        """``shading`` is the fragment shader of colour renders, fixed for the
        renderer's life (a spec's ``renders.shading``): 'pbr' (pyrender's, the
        default) or 'phong' (see the module docstring); depth and silhouettes
        are the same."""
        if shading not in SHADINGS:
            raise PvnetDataError(f"shading: expected one of {', '.join(SHADINGS)}, got {shading!r}")
        self.gl = gl
        self.shading = shading
        self._meshes: dict = {}
        self._extents: dict[int, ObjectExtent] = {}
        self._contexts: "OrderedDict[tuple[int, int], _Context]" = OrderedDict()
        self._scene_contexts: dict[tuple[int, int], SceneGLContext] = {}

    def add_object(self, obj_id: int, mesh) -> None:
        """Upload ``mesh`` as object ``obj_id``; an id added again gets the new mesh."""
        self._meshes[obj_id] = mesh
        self._extents[obj_id] = ObjectExtent.of(mesh)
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

    def render(self, obj_id, R, t, K, width, height, lighting, material=None):
        ctx = self._context(width, height)
        R = np.asarray(R, np.float64)
        t = np.asarray(t, np.float64).reshape(3)
        camera = Camera.of(K, width, height, R, t, self._extents[obj_id].clip_range(R, t))
        set_intrinsics(ctx.camera, camera)
        ctx.scene.set_pose(ctx.camera_node, camera_pose_gl_in_obj(camera.R, camera.t))
        for oid, node in ctx.nodes.items():
            node.mesh.is_visible = oid == obj_id

        if lighting is None:
            depth = ctx.offscreen.render(ctx.scene, flags=pyrender.RenderFlags.DEPTH_ONLY)
            return RenderResult(None, np.ascontiguousarray(depth, dtype=np.float32))
        ambient = np.asarray(lighting.ambient, np.float64)
        if lighting.environment is not None:  # no image-based light here: the photo's mean colour as ambient
            ambient = ambient + lighting.environment_strength * srgb_to_linear(lighting.environment).mean(axis=(0, 1))
        ctx.scene.ambient_light = ambient
        ctx.set_lights(object_lamps(lighting, R, t))
        if material is not None:
            ctx.set_material(obj_id, material)
        try:
            color, depth = ctx.offscreen.render(ctx.scene, flags=pyrender.RenderFlags.NONE)
        finally:
            if material is not None:
                ctx.set_material(obj_id, None)
        return RenderResult(np.ascontiguousarray(color[..., :3]), np.ascontiguousarray(depth, dtype=np.float32))

    def render_scene(self, scene, R_cam_from_world, t_cam_from_world, K, width, height):
        """A :class:`pvnet_data.generation.scene.Scene` from a camera: colour,
        depth and the instance-index image (:mod:`renderers.pyrender_scene`)."""
        return self._scene_context(width, height).render(scene, R_cam_from_world, t_cam_from_world, K)

    def render_scene_labels(self, scene, R_cam_from_world, t_cam_from_world, K, width, height):
        """Depth and ids of a scene only (``rgb`` None: no colour pass), for a
        backend that draws the colour itself (the Cycles backend)."""
        return self._scene_context(width, height).render(scene, R_cam_from_world, t_cam_from_world, K, colour=False)

    def render_scene_silhouette(self, scene, j, R, t, K, width, height):
        """The depth of ``scene.objects[j]`` alone at ``R``, ``t`` (camera from
        object) under ``K``, a ``width`` x ``height`` image: what
        ``render(obj_id, R, t, K, width, height, None)`` gives, pixel for
        pixel, drawn in the context that holds the scene (no context switch,
        no mesh of its own: :meth:`renderers.pyrender_scene.SceneGLContext.silhouette`);
        a :class:`~pvnet_data.generation.renderer.RenderResult` without colour,
        or None where it cannot be drawn there (then ``render`` draws it): the
        object is no added object's mesh, the scene is in no context, the
        image is larger than the scene's."""
        obj = scene.objects[j]
        if obj.obj_id is None or self._meshes.get(obj.obj_id) is not obj.mesh:
            return None
        ctx = next((c for c in self._scene_contexts.values() if c.built is not None and c.built.key == scene.key),
                   None)
        if ctx is None:
            return None
        R = np.asarray(R, np.float64)
        t = np.asarray(t, np.float64).reshape(3)
        camera = Camera.of(K, width, height, R, t, self._extents[obj.obj_id].clip_range(R, t))  # as render's
        depth = ctx.silhouette(scene, j, camera)
        return None if depth is None else RenderResult(None, depth)

    def _scene_context(self, width, height) -> SceneGLContext:
        size = (int(width), int(height))
        ctx = self._scene_contexts.get(size)
        if ctx is None:
            try:
                ctx = self._scene_contexts[size] = SceneGLContext(size[0], size[1], self.shading)
            except Exception as exc:
                raise PvnetDataError(
                    f"--gl {self.gl}: cannot create an OpenGL context ({type(exc).__name__}: {exc}). "
                    + _INSTALL_HINT[self.gl]) from None
        return ctx

    def close(self) -> None:
        for ctx in [*self._contexts.values(), *self._scene_contexts.values()]:
            ctx.delete()
        self._contexts.clear()
        self._scene_contexts.clear()


__all__ = ["PyrenderRenderer"]
