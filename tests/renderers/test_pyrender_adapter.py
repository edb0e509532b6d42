"""renderers/pyrender_adapter.py: the pyrender internals it relies on, checked
in the installed pyrender; that it renders single-sampled and patches pyrender
only while it runs; and the bounds it gives a mesh against its vertices
(OSMesa, like the rest of the suite)."""

from __future__ import annotations

import inspect
import os

import numpy as np
import pytest
import trimesh

from pvnet_data.renderers import create_renderer

pytestmark = pytest.mark.gl


def _params(fn) -> list[tuple[str, object]]:
    return [(p.name, p.default) for p in inspect.signature(fn).parameters.values()]


def _code_names(fn) -> set[str]:
    return set(fn.__code__.co_names)


def test_the_pyrender_internals_the_adapter_relies_on():
    """Fails when a pyrender release renames or reshapes what the adapter uses
    (see its module docstring); then rework renderers/pyrender_adapter.py."""
    create_renderer("osmesa", 1)  # sets the OpenGL platform before pyrender loads OpenGL
    import pyrender
    import pyrender.renderer as pr
    from OpenGL import GL
    from pyrender.shader_program import ShaderProgram, ShaderProgramCache

    version = f"pyrender {pyrender.__version__}"
    # 1. single-sampled framebuffers: the method allocates through the module
    # global (looked up at call time), and the renderer calls it through self.
    assert pr.glRenderbufferStorageMultisample is GL.glRenderbufferStorageMultisample, version
    assert "glRenderbufferStorageMultisample" in _code_names(pr.Renderer._configure_main_framebuffer), version
    callers = [n for n, f in vars(pr.Renderer).items() if inspect.isfunction(f) and n != "_configure_main_framebuffer"
               and "_configure_main_framebuffer" in _code_names(f)]
    assert callers, f"{version}: nothing calls Renderer._configure_main_framebuffer"
    assert _params(pr.Renderer._configure_main_framebuffer) == [("self", inspect.Parameter.empty)], version
    # The OffscreenRenderer keeps its Renderer in _renderer, made in _create.
    assert "_renderer" in _code_names(pyrender.OffscreenRenderer._create), version
    assert "_renderer" in _code_names(pyrender.OffscreenRenderer.render), version
    # 2. the shader cache: the Renderer's _program_cache, asked for programs by
    # get_program (with mesh.frag for the PBR colour pass) and emptied by clear().
    assert "_program_cache" in _code_names(pr.Renderer.__init__), version
    users = [f for f in vars(pr.Renderer).values() if inspect.isfunction(f) and "get_program" in _code_names(f)]
    assert users, f"{version}: the Renderer asks its cache for no program"
    assert any("mesh.frag" in f.__code__.co_consts for f in vars(pr.Renderer).values() if inspect.isfunction(f)), \
        f"{version}: the PBR fragment shader is no longer mesh.frag"
    assert _params(ShaderProgramCache.get_program) == [
        ("self", inspect.Parameter.empty), ("vertex_shader", inspect.Parameter.empty),
        ("fragment_shader", inspect.Parameter.empty), ("geometry_shader", None), ("defines", None)], version
    cache = ShaderProgramCache()
    assert cache._program_cache == {} and "_program_cache" in _code_names(ShaderProgramCache.clear), version
    for name in ("mesh.vert", "mesh.frag"):
        assert os.path.isfile(os.path.join(cache.shader_dir, name)), f"{version}: no {name} in its shader_dir"
    assert _params(ShaderProgram.__init__) == [
        ("self", inspect.Parameter.empty), ("vertex_shader", inspect.Parameter.empty),
        ("fragment_shader", inspect.Parameter.empty), ("geometry_shader", None), ("defines", None)], version
    # 4. kept shadow maps: render calls the pass through self, once per light node; the
    # lighting binds the light's shadow_texture, whose camera is the scene's and the light's only.
    assert "_shadow_mapping_pass" in _code_names(pr.Renderer.render), version
    assert _params(pr.Renderer._shadow_mapping_pass) == [
        ("self", inspect.Parameter.empty), ("scene", inspect.Parameter.empty),
        ("light_node", inspect.Parameter.empty), ("flags", inspect.Parameter.empty)], version
    assert "shadow_texture" in _code_names(pr.Renderer._bind_lighting), version
    assert "main_camera_node" not in _code_names(pr.Renderer._get_light_cam_matrices), version
    assert {"centroid", "scale"} <= _code_names(pr.Renderer._get_light_cam_matrices), version
    # 5. colour without depth, a region: the readers read the renderer's viewport from (0, 0);
    # the OffscreenRenderer's platform makes its context current.
    for reader in (pr.Renderer.read_color_buf, pr.Renderer.read_depth_buf):
        assert _params(reader) == [("self", inspect.Parameter.empty)], version
        assert {"viewport_width", "viewport_height", "glReadPixels"} <= _code_names(reader), version
    assert isinstance(pr.Renderer.viewport_width, property) and pr.Renderer.viewport_width.fset is not None, version
    assert {"_platform", "make_current", "make_uncurrent", "supports_framebuffers"} <= _code_names(
        pyrender.OffscreenRenderer.render), version


def test_the_adapter_renders_single_sampled_and_patches_pyrender_only_while_it_runs():
    """The framebuffer that EGL renders into, made here on OSMesa (where pyrender
    itself draws into OSMesa's buffer), has single-sampled storage; pyrender's
    module global is OpenGL's function before, between and after."""
    import trimesh

    renderer = create_renderer("osmesa", 1, shading="phong")
    import pyrender.renderer as pr
    from OpenGL import GL

    from pvnet_data.generation.sampling import Lighting, PointLight
    from pvnet_data.renderers.pyrender_adapter import PHONG_SHADER, ProgramCache

    storage = GL.glRenderbufferStorageMultisample
    assert pr.glRenderbufferStorageMultisample is storage  # importing the renderer patched nothing
    try:
        renderer.add_object(1, trimesh.creation.box((0.1, 0.1, 0.1)))
        lighting = Lighting((PointLight(np.zeros(3), np.ones(3), 1.0),), np.full(3, 0.3))
        K = np.array([[100.0, 0, 32], [0, 100, 24], [0, 0, 1]])
        out = renderer.render(1, np.eye(3), np.array([0.0, 0.0, 0.5]), K, 64, 48, lighting)
        assert out.mask.any() and out.rgb.any()
        (ctx,) = renderer._contexts.values()
        inner = ctx.offscreen._renderer
        assert isinstance(inner._program_cache, ProgramCache)
        assert str(PHONG_SHADER) in {p.fragment_shader for p in inner._program_cache._program_cache.values()}
        assert pr.glRenderbufferStorageMultisample is storage

        inner._configure_main_framebuffer()  # what pyrender runs before each frame on EGL
        assert pr.glRenderbufferStorageMultisample is storage
        for buffer in (inner._main_cb_ms, inner._main_db_ms):
            GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, buffer)
            assert GL.glGetRenderbufferParameteriv(GL.GL_RENDERBUFFER, GL.GL_RENDERBUFFER_SAMPLES) == 0
        GL.glBindRenderbuffer(GL.GL_RENDERBUFFER, 0)
    finally:
        renderer.close()


def test_kept_shadow_maps_skip_the_pass_for_that_renderer_only_while_open():
    create_renderer("osmesa", 1).close()  # the OpenGL platform, before pyrender loads OpenGL
    import pyrender

    from pvnet_data.renderers.pyrender_adapter import kept_shadow_maps

    a, b = pyrender.OffscreenRenderer(8, 8), pyrender.OffscreenRenderer(8, 8)
    try:
        pass_of = type(a._renderer)._shadow_mapping_pass
        with kept_shadow_maps(a):
            assert a._renderer._shadow_mapping_pass(None, None, 0) is None  # a no-op, even for no scene
            assert b._renderer._shadow_mapping_pass.__func__ is pass_of
        assert "_shadow_mapping_pass" not in vars(a._renderer)
        assert a._renderer._shadow_mapping_pass.__func__ is pass_of
    finally:
        a.delete()
        b.delete()


def test_a_mesh_gets_the_bounds_of_all_its_primitives():
    create_renderer("osmesa", 1).close()  # the OpenGL platform, before pyrender loads OpenGL
    import pyrender

    from pvnet_data.renderers.pyrender_adapter import with_bounds

    a = trimesh.creation.box((0.1, 0.2, 0.3))
    b = trimesh.creation.icosphere(1, 0.05)
    b.apply_translation([0.4, -0.3, 0.0])
    mesh = pyrender.Mesh([pyrender.Mesh.from_trimesh(m).primitives[0] for m in (a, b)])
    points = np.concatenate([a.vertices, b.vertices])
    np.testing.assert_allclose(with_bounds(mesh).bounds, [points.min(axis=0), points.max(axis=0)], atol=1e-7)
