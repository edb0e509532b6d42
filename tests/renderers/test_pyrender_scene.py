"""Scenes on pyrender (renderers/pyrender_scene.py): the camera it makes of K
projects as K does (checked through pyrender's own projection matrix, pixel
centres at i + 0.5 in its window), and a scene's ids and depth are a ray
cast's; a colour-less pass gives the same labels (OSMesa)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pvnet_data.generation.materials import Material
from pvnet_data.generation.renderer import Camera
from pvnet_data.generation.scene import Scene, SceneLight, SceneObject, room_surfaces
from pvnet_data.geometry import look_at_R_cam_from_obj, make_T
from pvnet_data.renderers import create_renderer

from raycast import raycast_scene

pytestmark = pytest.mark.gl

W, H = 96, 72
K = np.array([[90.0, 0.0, 47.2], [0.0, 80.0, 36.9], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def renderer():
    r = create_renderer("osmesa", 1)
    yield r
    r.close()


def test_the_camera_projects_as_k(renderer):
    import pyrender

    from pvnet_data.renderers.pyrender_scene import set_intrinsics

    camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0)
    set_intrinsics(camera, Camera.of(K, W, H, np.eye(3), np.zeros(3), (0.2, 3.0)))
    P = camera.get_projection_matrix(W, H)
    X = np.random.default_rng(2).uniform([-0.3, -0.2, 0.3], [0.3, 0.2, 2.5], size=(20, 3))  # OpenCV camera frame
    clip = np.c_[X * [1.0, -1.0, -1.0], np.ones(len(X))] @ P.T  # OpenGL's camera looks down -z, y up
    ndc = clip[:, :3] / clip[:, 3:]
    window = np.c_[(ndc[:, 0] + 1) / 2 * W, (1 - ndc[:, 1]) / 2 * H]  # rows from the top, as pyrender reads out
    uv = X @ K.T
    np.testing.assert_allclose(window - 0.5, uv[:, :2] / uv[:, 2:], atol=1e-9)  # pixel i's centre: i + 0.5
    near = np.c_[0.0, 0.0, -0.2, 1.0] @ P.T
    far = np.c_[0.0, 0.0, -3.0, 1.0] @ P.T
    assert near[0, 2] / near[0, 3] == pytest.approx(-1.0) and far[0, 2] / far[0, 3] == pytest.approx(1.0)


def _scene() -> Scene:
    box = trimesh.creation.box((0.3, 0.2, 0.25))
    ball = trimesh.creation.icosphere(2, 0.12)
    objects = (SceneObject(box, make_T(np.eye(3), [0.0, 0.0, 0.125]), Material((0.5, 1.0, 1.0), 0.3, 0.0), 1),
               SceneObject(ball, make_T(np.eye(3), [0.3, 0.25, 0.12])))
    surfaces = room_surfaces(3.0, 2.0, 0.5, np.full((4, 4, 3), 120, np.uint8), np.ones(3))
    lights = (SceneLight("directional", np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]), np.ones(3), 2.0),)
    return Scene(("test", 0), objects, surfaces, lights, np.full(3, 0.2), extent_m=4.0)


def test_a_scene_s_ids_and_depth_are_a_ray_cast_s(renderer):
    scene = _scene()
    d = np.array([0.6, -0.8, 0.7])
    R = look_at_R_cam_from_obj(d / np.linalg.norm(d))
    t = -R @ (np.array([0.1, 0.1, 0.1]) + 1.4 * d / np.linalg.norm(d))
    out = renderer.render_scene(scene, R, t, K, W, H)
    ids, z = raycast_scene(scene, R, t, K, W, H)
    assert {1, 2} <= set(np.unique(out.ids)) and out.rgb.shape == (H, W, 3)
    differ = out.ids != ids
    assert differ.sum() <= 4, differ.sum()  # both sample pixel centres: a pixel on an edge may round either way
    both = (z > 0) & ~differ
    np.testing.assert_allclose(out.depth[both], z[both], atol=1e-3)  # 24-bit depth over the room's range
    labels = renderer.render_scene_labels(scene, R, t, K, W, H)
    assert labels.rgb is None
    np.testing.assert_array_equal(labels.ids, out.ids)
    np.testing.assert_array_equal(labels.depth, out.depth)


def _shadowed_scene(key, shift=0.0) -> Scene:
    """Objects on a floor under a directional and a spot light, both casting shadows."""
    box = trimesh.creation.box((0.3, 0.2, 0.25))
    ball = trimesh.creation.icosphere(2, 0.12)
    objects = (SceneObject(box, make_T(np.eye(3), [shift, 0.0, 0.125]), Material((0.5, 1.0, 1.0), 0.3, 0.0), 1),
               SceneObject(ball, make_T(np.eye(3), [0.3, 0.25 - shift, 0.12])))
    texture = np.random.default_rng(3).integers(40, 220, (16, 16, 3)).astype(np.uint8)
    surfaces = room_surfaces(3.0, 2.0, 0.5, texture, np.ones(3))
    lights = (SceneLight("directional", np.array([0.0, 0.0, 1.9]), np.array([0.3, -0.2, -1.0]) / np.sqrt(1.13),
                         np.ones(3), 2.5),
              SceneLight("spot", np.array([-0.8, 0.6, 1.2]), -np.array([-0.8, 0.6, 1.1]) / np.sqrt(2.21),
                         np.ones(3), 4.0, np.radians(40.0)))
    return Scene(key, objects, surfaces, lights, np.full(3, 0.15), shadows=True, extent_m=4.0)


def _view(k):
    d = np.array([np.cos(k), np.sin(k), 0.9])
    d /= np.linalg.norm(d)
    R = look_at_R_cam_from_obj(d)
    return R, -R @ (np.array([0.1, 0.1, 0.1]) + 1.5 * d)


@pytest.fixture()
def passes(monkeypatch):
    """The shadow maps pyrender draws, counted (its pass, wrapped in its class)."""
    renderer = create_renderer("osmesa", 1)
    import pyrender.renderer as pr

    drawn = []
    original = pr.Renderer._shadow_mapping_pass

    def counted(self, scene, light_node, flags):
        drawn.append(light_node)
        return original(self, scene, light_node, flags)

    monkeypatch.setattr(pr.Renderer, "_shadow_mapping_pass", counted)
    yield renderer, drawn
    renderer.close()


def test_a_view_with_the_kept_shadow_maps_is_the_view_with_maps_drawn_afresh(passes):
    """A scene's first view draws its lights' shadow maps, later views keep
    them; each kept view is pixel for pixel the same view with its maps drawn
    afresh, in this process. A new scene (its objects moved) draws them again."""
    renderer, drawn = passes
    scene = _shadowed_scene(("shadows", 0))
    renderer.render_scene(scene, *_view(0.3), K, W, H)
    assert len(drawn) == 2  # the first view: a map for each light
    ctx = renderer._scene_contexts[(W, H)]
    for k in (1.4, 2.6, 4.0):
        n = len(drawn)
        kept = renderer.render_scene(scene, *_view(k), K, W, H)
        assert len(drawn) == n, "a later view drew the shadow maps again"
        ctx.keep_shadow_maps = False
        try:
            fresh = renderer.render_scene(scene, *_view(k), K, W, H)
        finally:
            ctx.keep_shadow_maps = True
        assert len(drawn) == n + 2
        np.testing.assert_array_equal(kept.rgb, fresh.rgb)
        np.testing.assert_array_equal(kept.depth, fresh.depth)
        np.testing.assert_array_equal(kept.ids, fresh.ids)
    n = len(drawn)
    moved = _shadowed_scene(("shadows", 1), shift=0.2)
    first = renderer.render_scene(moved, *_view(1.4), K, W, H)
    assert len(drawn) == n + 2, "a new scene kept the last scene's shadow maps"
    ctx.keep_shadow_maps = False
    again = renderer.render_scene(moved, *_view(1.4), K, W, H)
    np.testing.assert_array_equal(first.rgb, again.rgb)
    # The comparisons mean something: the shadows show in the view.
    unshadowed = renderer.render_scene(Scene(("shadows", 2), moved.objects, moved.surfaces, moved.lights,
                                             moved.ambient, shadows=False, extent_m=4.0), *_view(1.4), K, W, H)
    assert np.count_nonzero(np.any(unshadowed.rgb != first.rgb, axis=2)) > 50


def test_a_node_moved_between_views_draws_the_shadow_maps_again(passes):
    renderer, drawn = passes
    scene = _shadowed_scene(("moved", 0))
    renderer.render_scene(scene, *_view(0.3), K, W, H)
    b = renderer._scene_contexts[(W, H)].built
    node = b.object_nodes[0]
    pose = node.matrix
    moved = pose.copy()
    moved[0, 3] += 0.1
    b.pr.set_pose(node, moved)
    drawn.clear()
    renderer.render_scene(scene, *_view(1.0), K, W, H)
    assert len(drawn) == 2
    b.pr.set_pose(node, pose)
    renderer.render_scene(scene, *_view(1.0), K, W, H)
    assert len(drawn) == 4


def test_a_target_s_silhouette_in_the_scene_s_context_is_its_own_render_s(passes):
    """render_scene_silhouette (the scene's context, a corner of its viewport)
    gives the silhouette that render(obj_id, ...) of the object alone gives,
    pixel for pixel, at tiles of several sizes, and its depth to float32's
    rounding (the rasterizer interpolates depth from its own bins of the
    larger buffer); None for a tile larger than the view. The scene's next
    view keeps its shadow maps and is unchanged."""
    from pvnet_data.geometry import shift_K

    renderer, drawn = passes
    scene = _shadowed_scene(("silhouettes", 0))
    box = scene.objects[0].mesh
    renderer.add_object(1, box)
    view = renderer.render_scene(scene, *_view(0.3), K, W, H)
    drawn.clear()
    T_world = scene.objects[0].T_world_from_obj
    for k, (tile, x0, y0) in enumerate([(32, 20, 10), (64, 10, 2), (72, -8, -5), (48, 40, 30)]):
        R_w, t_w = _view(0.3 + 0.7 * k)
        T = make_T(R_w, t_w) @ T_world
        Kt = shift_K(K, x0, y0)
        got = renderer.render_scene_silhouette(scene, 0, T[:3, :3], T[:3, 3], Kt, tile, tile)
        want = renderer.render(1, T[:3, :3], T[:3, 3], Kt, tile, tile, None)
        assert got is not None and got.mask.any() and not got.mask.all()
        np.testing.assert_array_equal(got.mask, want.mask)
        np.testing.assert_allclose(got.depth, want.depth, rtol=1e-6, atol=0)
    assert renderer.render_scene_silhouette(scene, 0, T[:3, :3], T[:3, 3], K, 128, 128) is None  # > 96 x 72
    assert renderer.render_scene_silhouette(scene, 1, T[:3, :3], T[:3, 3], K, 32, 32) is None  # no added object
    again = renderer.render_scene(scene, *_view(0.3), K, W, H)
    assert not drawn
    np.testing.assert_array_equal(again.rgb, view.rgb)
    np.testing.assert_array_equal(again.ids, view.ids)
