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

from pbr_sets import look_at_floor, normal_rgb, pbr_scene, sun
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


def test_a_pbr_set_s_colour_map_is_what_the_room_shows(renderer, tmp_path):
    """Under ambient light alone a room pixel is pyrender's shading of the
    colour map's texel, worked out here (sRGB decoded, times the ambient,
    pyrender's gamma of 2.2); a folder holding the same picture as a plain
    image gives the same pixels."""
    import cv2

    rgb = np.array([200, 60, 40])
    scene = pbr_scene(tmp_path, "colour", (), ambient=0.8, color=tuple(rgb))
    image, floor = look_at_floor(renderer, K, W, H, scene)
    c = rgb / 255.0
    linear = np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)
    expected = np.rint(255.0 * np.clip((0.8 * linear) ** (1 / 2.2), 0, 1))
    room = np.abs(image - expected).max(axis=2) <= 1
    assert room[floor].all() and room.mean() > 0.95  # the floor, and the walls but the ceiling's rim
    (tmp_path / "plain").mkdir()
    cv2.imwrite(str(tmp_path / "plain" / "red.png"), np.full((600, 600, 3), rgb[::-1], np.uint8))
    plain, _ = look_at_floor(renderer, K, W, H, pbr_scene(tmp_path, "plain", (), ambient=0.8, folder=tmp_path / "plain"))
    np.testing.assert_array_equal(plain, image)


def test_a_pbr_set_s_roughness_map_sets_the_highlight(renderer, tmp_path):
    """A sun whose mirror image on the floor is in view: a smooth roughness map
    (64 / 255) shows a highlight that a rough one (255) spreads out, and a map
    of one value draws what that roughness as a constant draws (the map is
    read where pyrender's shader reads roughness)."""
    lights = [sun(-np.array([0.0, 1.2, 1.0]))]  # travelling down towards -y: mirrored into the camera at AT
    smooth, floor = look_at_floor(renderer, K, W, H, pbr_scene(tmp_path, "smooth", lights, roughness_value=64))
    rough, _ = look_at_floor(renderer, K, W, H, pbr_scene(tmp_path, "rough", lights, roughness_value=255))
    constant, _ = look_at_floor(renderer, K, W, H, pbr_scene(tmp_path, "constant", lights, roughness=64 / 255))
    assert smooth[floor].sum(axis=1).max() > rough[floor].sum(axis=1).max() + 90
    assert np.abs(smooth - rough)[floor].max() > 60
    assert np.abs(smooth - constant).max() <= 2


def test_a_pbr_set_s_normal_map_tilts_the_shading(renderer, tmp_path):
    """A sun from +x (travelling towards -x): the floor's texture u runs along
    +x and v along +y, so a normal map tilted towards +u faces the sun and is
    brighter than a flat one, towards -u darker, and towards +v (away from the
    sun's plane) darker too, by Lambert's cosine (n . l over the flat
    floor's); a flat map draws what no map does; a NormalDX map is its
    NormalGL twin with green flipped."""
    lights = [sun([-1.0, 0.0, -1.0])]
    tilt = np.sin(np.radians(30.0)), np.cos(np.radians(30.0))

    floor = None

    def floor_mean(key, **maps):
        nonlocal floor
        image, floor = look_at_floor(renderer, K, W, H, pbr_scene(tmp_path, key, lights, roughness_value=255, **maps))
        return image, float(np.median(image[floor][:, 0]))  # red, the colour map's brightest channel

    none, _ = floor_mean("none")
    flat, flat_lit = floor_mean("flat", normal=(128, 128, 255))  # 128 / 255 is a hair off 0.5: lit the same
    assert np.abs(flat - none)[floor].max() <= 1  # (the walls, lit at grazing angles, show the hair)
    _, plus_u = floor_mean("+u", normal=normal_rgb([tilt[0], 0, tilt[1]]))
    _, minus_u = floor_mean("-u", normal=normal_rgb([-tilt[0], 0, tilt[1]]))
    plus_v, plus_v_lit = floor_mean("+v", normal=normal_rgb([0, tilt[0], tilt[1]]))
    cos = {"+u": np.cos(np.radians(15.0)), "-u": np.cos(np.radians(75.0)), "+v": tilt[1] * np.sqrt(0.5)}
    for name, got in (("+u", plus_u), ("-u", minus_u), ("+v", plus_v_lit)):  # linear light ~ pixel ** 2.2
        assert (got / flat_lit) ** 2.2 == pytest.approx(cos[name] / np.sqrt(0.5), rel=0.08), name
    r, g, b = normal_rgb([0, tilt[0], tilt[1]])
    dx, _ = floor_mean("+v dx", normal=(r, 255 - g, b), normal_word="NormalDX")
    np.testing.assert_array_equal(dx, plus_v)


def test_a_pbr_set_s_metallic_map_is_read_as_metallic(renderer, tmp_path):
    """Under a sun, a metallic map of 255 turns the rough floor's diffuse
    light into its colour's specular (much darker here), one of 0 draws what
    no map does (metallic 0, roughness its map's); so the map is read where
    pyrender's shader reads metallic, beside roughness in one texture."""
    lights = [sun([-1.0, 0.0, -1.0])]
    none, floor = look_at_floor(renderer, K, W, H, pbr_scene(tmp_path, "no metal", lights, roughness_value=255))
    zero, _ = look_at_floor(renderer, K, W, H, pbr_scene(tmp_path, "metal 0", lights, roughness_value=255, metallic=0))
    metal, _ = look_at_floor(renderer, K, W, H, pbr_scene(tmp_path, "metal", lights, roughness_value=255,
                                                          metallic=255))
    np.testing.assert_array_equal(zero, none)
    assert np.median(metal[floor][:, 0]) < np.median(none[floor][:, 0]) - 30
