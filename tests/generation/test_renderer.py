"""The render values (pvnet_data/generation/renderer.py) against what they
mean, computed another way: the camera from K (and no skew), the depth range
holds the object at any pose, the lamps go back where they are in the camera
frame, a lamp's watts are 4 pi its candela. No renderer needed."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from pvnet_data.generation.renderer import Camera, ObjectExtent, RenderResult, object_lamps
from pvnet_data.generation.sampling import Lighting, PointLight

K = np.array([[500.0, 0.0, 319.5], [0.0, 480.0, 241.0], [0.0, 0.0, 1.0]])


def test_the_camera_is_k_and_refuses_skew():
    cam = Camera.of(K.tolist(), 640.0, 480, np.eye(3).tolist(), [[0.0], [0.0], [1.0]], (0.1, 2))
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (500.0, 480.0, 319.5, 241.0)
    assert (cam.width, cam.height, cam.near, cam.far) == (640, 480, 0.1, 2.0)
    assert cam.K.dtype == cam.R.dtype == cam.t.dtype == np.float64 and cam.t.shape == (3,)
    X = np.array([0.1, -0.2, 1.5])  # the pinhole's pixel of a point, as the class's numbers give it
    u, v = cam.fx * X[0] / X[2] + cam.cx, cam.fy * X[1] / X[2] + cam.cy
    np.testing.assert_allclose([u, v, 1.0], K @ X / X[2])
    skewed = K.copy()
    skewed[0, 1] = 0.5
    with pytest.raises(ValueError, match=r"no skew; K\[0, 1\] must be 0"):
        Camera.of(skewed, 640, 480, np.eye(3), np.zeros(3), (0.1, 1.0))


def test_the_extent_is_the_box_centre_and_the_farthest_vertex():
    box = trimesh.creation.box((0.2, 0.4, 0.1))
    box.apply_translation([1.0, -2.0, 0.5])
    extent = ObjectExtent.of(box)
    np.testing.assert_allclose(extent.center, [1.0, -2.0, 0.5])
    assert extent.radius == pytest.approx(0.5 * np.sqrt(0.2 ** 2 + 0.4 ** 2 + 0.1 ** 2))


def test_the_depth_range_holds_the_object_at_any_pose():
    mesh = trimesh.creation.icosphere(2, 0.05)
    mesh.apply_translation([0.02, 0.0, -0.01])
    mesh.vertices[0] *= 3.0  # a spike: the farthest vertex sets the radius
    extent = ObjectExtent.of(mesh)
    rng = np.random.default_rng(3)
    for _ in range(50):
        R = Rotation.random(random_state=rng).as_matrix()
        t = np.array([*rng.uniform(-0.1, 0.1, 2), rng.uniform(0.1, 1.5)])
        near, far = extent.clip_range(R, t)
        z = (np.asarray(mesh.vertices) @ R.T + t)[:, 2]
        assert near >= 1e-3 and (near < z.min() or near == 1e-3) and far > z.max()
    near, far = extent.clip_range(np.eye(3), np.zeros(3))  # the camera inside the object
    assert near == 1e-3 and far > extent.radius


def test_lamps_are_placed_in_the_object_frame_with_their_power_in_watts():
    R = Rotation.from_euler("xyz", [20, -40, 75], degrees=True).as_matrix()
    t = np.array([0.05, -0.02, 0.7])
    lights = (PointLight(np.array([0.3, 0.1, -0.2]), np.array([1.0, 0.5, 0.2]), 2.5),
              PointLight(np.array([-0.1, 0.4, 0.3]), np.ones(3), 0.0))
    lamps = object_lamps(Lighting(lights, np.zeros(3)), R, t)
    for lamp, light in zip(lamps, lights):
        np.testing.assert_allclose(R @ lamp.position + t, light.position_cam, atol=1e-12)
        np.testing.assert_array_equal(lamp.color, light.color)
        # Blender's point lamp of P watts radiates P / (4 pi) W/sr: the candela it stands for
        assert lamp.power_w / (4.0 * np.pi) == pytest.approx(light.intensity)
    assert lamps[1].power_w == 0.0


def test_a_result_is_masked_where_it_has_depth():
    depth = np.array([[0.0, 0.5], [1.25, 0.0]], np.float32)
    np.testing.assert_array_equal(RenderResult(None, depth).mask, [[False, True], [True, False]])
