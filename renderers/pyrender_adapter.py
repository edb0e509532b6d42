"""The one place where pvnet-data reaches into pyrender's internals.

pyrender 0.1.45 offers no public way to do two things the renderer needs, so
:func:`adapt` does them to each ``pyrender.OffscreenRenderer`` right after it is
made, explicitly and for that instance only. Importing this module changes
nothing in pyrender; no other module of pvnet-data touches pyrender's private names.

1. **Single-sampled framebuffers.** Where pyrender renders into framebuffers
   (EGL), ``Renderer._configure_main_framebuffer`` allocates the buffers it
   draws into with ``glRenderbufferStorageMultisample(..., 4, ...)`` and reads
   depth back from one of the 4 samples, which is not at the pixel centre.
   The wrapper :func:`adapt` puts on that method points the name
   ``glRenderbufferStorageMultisample`` in ``pyrender.renderer``'s globals
   (``from OpenGL.GL import *`` put it there, and the method looks it up there
   at call time) at a 0-sample version while the method runs, and restores
   OpenGL's function when it returns, so every other pyrender call still sees
   OpenGL's own function. Colour, depth and mask are then sampled at pixel
   centres, as on OSMesa, where pyrender uses no framebuffer (it draws into
   OSMesa's own single-sampled buffer) and the wrapper never runs. Contexts
   render on one thread each, so the swap is not seen by another render.
2. **A shader cache per context** (:class:`ProgramCache`, installed as the
   instance's ``Renderer._program_cache``). pyrender keys its cache by
   ``OpenGL.contextdata.getContext()``, but on OSMesa PyOpenGL hands out a new
   pointer object per call, so the key never matched: every frame recompiled
   its shaders and the cache grew without bound. This cache is keyed by shader
   files and defines, and is where the ``phong`` shading swaps pyrender's PBR
   fragment shader for :data:`PHONG_SHADER`.

3. **Mesh bounds without ``np.infty``.** pyrender 0.1.45's ``Mesh.bounds``
   starts from ``np.infty``, which numpy 2 removed; scenes need the bounds
   (the directional lights' shadow cameras are fit to the scene's).
   :func:`with_bounds` computes them from the primitives, as pyrender would,
   into the mesh's ``_bounds``, which the property returns when it is set.

4. **Shadow maps kept** (:func:`kept_shadow_maps`). ``Renderer.render``
   draws every shadow-casting light's shadow map again
   (``_shadow_mapping_pass``, into the light's ``shadow_texture``) on every
   render with a ``SHADOWS_*`` flag, then the forward pass samples those
   textures. A directional or spot light's map depends on the scene's meshes
   (their poses and the scene's bounds, which fit the directional lights'
   shadow cameras: ``_get_light_cam_matrices``) and the light, never on the
   camera; while :func:`kept_shadow_maps` is open, the pass is a no-op for
   that renderer (an attribute of the instance shadows the class's method),
   so the forward pass samples the maps the last render drew. Whoever keeps
   them decides when they are still the scene's (:mod:`renderers.pyrender_scene`).
5. **Colour without depth, a region** (:func:`render_colour`,
   :func:`render_depth_region`). On OSMesa ``OffscreenRenderer.render`` reads
   both buffers back after every render; a pass whose depth is not wanted
   reads its colour alone (``Renderer.render``, then ``read_color_buf``), and
   a pass may draw into the viewport's lower-left ``w x h`` corner of a
   larger context, exactly as a context of that size would draw it (pyrender
   computes the projection and the viewport from ``Renderer.viewport_width``
   and ``viewport_height``), its clear kept to that corner by a scissor box,
   and read that corner back.

What this relies on in the installed pyrender is checked by
``tests/renderers/test_pyrender_adapter.py::test_the_pyrender_internals_the_adapter_relies_on``
(which fails when a pyrender release renames or reshapes any of it):
``OffscreenRenderer._renderer`` and ``_platform`` (``make_current``,
``make_uncurrent``, ``supports_framebuffers``); ``Renderer._program_cache``;
``Renderer._configure_main_framebuffer`` calling the module global
``glRenderbufferStorageMultisample``; ``ShaderProgramCache.get_program``'s
signature, its ``_program_cache`` dict (which ``clear()`` deletes) and
``shader_dir``; ``ShaderProgram(vertex_shader, fragment_shader,
geometry_shader, defines)`` taking shader file paths; ``Mesh._bounds``;
``Renderer.render`` calling ``self._shadow_mapping_pass(scene, light_node,
flags)`` and the forward pass binding ``light.shadow_texture``;
``Renderer.read_color_buf`` and ``read_depth_buf`` reading the viewport's
size from the lower-left corner, and ``viewport_width``, ``viewport_height``
setting the size the next render draws at.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

import numpy as np

import pyrender.renderer as _pyrender_renderer
from pyrender.shader_program import ShaderProgram, ShaderProgramCache

__all__ = ["PHONG_SHADER", "ProgramCache", "adapt", "with_bounds", "kept_shadow_maps", "render_colour",
           "render_depth_region"]

#: The ``phong`` fragment shader, shipped as package data: pyrender's inputs and
#: uniforms (so that its vertex shader and uniform binding serve unchanged),
#: Lambert diffuse plus a weak Blinn-Phong highlight per light, ambient times
#: albedo, in a gamma-2 space (squares and a square root instead of the sRGB
#: curve and pow(1/2.2)). pyrender's ``ShaderProgram`` reads it from this path
#: and applies its ``#ifdef`` and define substitution, as for its own shaders.
PHONG_SHADER = Path(__file__).resolve().with_name("shaders") / "phong.frag"

_MULTISAMPLE_STORAGE = "glRenderbufferStorageMultisample"  # the name pyrender.renderer calls


class ProgramCache(ShaderProgramCache):
    """The shader programs of one context, keyed by shader files and defines;
    with ``shading`` 'phong', pyrender's PBR fragment shader (``mesh.frag``) is
    replaced by :data:`PHONG_SHADER`."""

    def __init__(self, shading: str = "pbr"):
        super().__init__()  # sets shader_dir (pyrender's shaders) and the _program_cache dict clear() empties
        self.shading = shading

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        defines = dict(defines or {})
        if fragment_shader == "mesh.frag" and self.shading == "phong":
            fragment_shader = str(PHONG_SHADER)
        key = (vertex_shader, fragment_shader, geometry_shader, tuple(sorted(defines.items())))
        program = self._program_cache.get(key)
        if program is None:
            path = lambda name: (None if name is None else name if os.path.isabs(name)  # noqa: E731
                                 else os.path.join(self.shader_dir, name))
            program = ShaderProgram(vertex_shader=path(vertex_shader), fragment_shader=path(fragment_shader),
                                    geometry_shader=path(geometry_shader), defines=defines)
            self._program_cache[key] = program
        return program


@contextmanager
def _single_sampled_storage():
    """While open, pyrender.renderer's ``glRenderbufferStorageMultisample``
    allocates 0 samples (a plain renderbuffer); OpenGL's function afterwards."""
    original = getattr(_pyrender_renderer, _MULTISAMPLE_STORAGE)

    def single_sample(target, samples, internalformat, width, height):
        original(target, 0, internalformat, width, height)

    setattr(_pyrender_renderer, _MULTISAMPLE_STORAGE, single_sample)
    try:
        yield
    finally:
        setattr(_pyrender_renderer, _MULTISAMPLE_STORAGE, original)


def adapt(offscreen, shading: str = "pbr") -> ProgramCache:
    """Adapt a fresh ``pyrender.OffscreenRenderer`` (points 1 and 2 of the module
    docstring); returns its :class:`ProgramCache`. Call it once per renderer,
    before its first render. Its viewport must never change size: on OSMesa
    pyrender would then make a new, unadapted ``Renderer``."""
    renderer = offscreen._renderer
    programs = renderer._program_cache = ProgramCache(shading)  # pyrender's own is still empty: nothing to free
    configure = renderer._configure_main_framebuffer

    def configure_single_sampled():
        with _single_sampled_storage():
            configure()

    # An attribute of this instance shadows the class's method: other pyrender
    # renderers in the process keep pyrender's multisampled framebuffers.
    renderer._configure_main_framebuffer = configure_single_sampled
    return programs


def with_bounds(mesh):
    """``mesh`` (a ``pyrender.Mesh``) with its bounds set from its primitives
    (point 3 of the module docstring); returns it."""
    lo = np.min([p.bounds[0] for p in mesh.primitives], axis=0)
    hi = np.max([p.bounds[1] for p in mesh.primitives], axis=0)
    mesh._bounds = np.array([lo, hi])
    return mesh


def _no_shadow_map(scene, light_node, flags) -> None:
    """``Renderer._shadow_mapping_pass`` while maps are kept: the light's map is left as it is."""


@contextmanager
def kept_shadow_maps(offscreen):
    """While open, renders of ``offscreen`` (a ``pyrender.OffscreenRenderer``)
    draw no shadow map: the forward pass samples each light's
    ``shadow_texture`` as the last render with shadows drew it (point 4 of
    the module docstring). The caller makes sure those maps are this scene's."""
    renderer = offscreen._renderer
    renderer._shadow_mapping_pass = _no_shadow_map  # the instance's: other renderers keep pyrender's pass
    try:
        yield
    finally:
        del renderer._shadow_mapping_pass


def render_colour(offscreen, scene, flags, seg_node_map=None) -> np.ndarray:
    """The colour buffer, (h, w, 3) uint8, of one render of ``scene`` by
    ``offscreen``, without reading its depth back on OSMesa (point 5 of the
    module docstring); where pyrender renders into framebuffers, which it
    reads in one go, its own render's colour."""
    platform = offscreen._platform
    if platform.supports_framebuffers():
        return offscreen.render(scene, flags, seg_node_map)[0]
    renderer = offscreen._renderer
    platform.make_current()
    try:
        renderer.viewport_width, renderer.viewport_height = offscreen.viewport_width, offscreen.viewport_height
        renderer.point_size = offscreen.point_size
        renderer.render(scene, flags, seg_node_map)
        return renderer.read_color_buf()
    finally:
        platform.make_uncurrent()


def render_depth_region(offscreen, scene, width: int, height: int) -> np.ndarray | None:
    """The depth, (height, width) float32 (0 where nothing is), of a
    depth-only render of ``scene`` drawn into the lower-left ``width x
    height`` corner of ``offscreen``'s viewport, exactly as a context of that
    size draws it (point 5); None where pyrender renders into framebuffers
    (EGL: a context of that size draws it) or the corner does not fit. A
    scissor box on the corner keeps the clear to it (pyrender clears the
    whole buffer, and the rest is left as it was; every render clears it)."""
    platform = offscreen._platform
    if platform.supports_framebuffers() or width > offscreen.viewport_width or height > offscreen.viewport_height:
        return None
    import pyrender
    from OpenGL import GL

    renderer = offscreen._renderer
    platform.make_current()
    try:
        renderer.viewport_width, renderer.viewport_height = int(width), int(height)
        renderer.point_size = offscreen.point_size
        GL.glScissor(0, 0, int(width), int(height))
        GL.glEnable(GL.GL_SCISSOR_TEST)  # pyrender never enables it: disabled again below
        renderer.render(scene, pyrender.RenderFlags.DEPTH_ONLY)
        return renderer.read_depth_buf()
    finally:
        GL.glDisable(GL.GL_SCISSOR_TEST)
        renderer.viewport_width, renderer.viewport_height = offscreen.viewport_width, offscreen.viewport_height
        platform.make_uncurrent()
