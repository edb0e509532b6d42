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
