"""Camera geometry against ground truth computed another way (OpenCV, hand-made cases)."""

from __future__ import annotations

import cv2
import numpy as np

from pvnet_data.geometry import (T_GL_FROM_CV, bbox_corners, bop_bbox, pixel_extent, camera_pose_gl_in_obj, invert_T,
                                 look_at_R_cam_from_obj, make_T, project_points, rotation_about_axis,
                                 rotation_between, shift_K)
from pvnet_data.generation.sampling import pose_from_view

K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_projection_matches_opencv():
    rng = np.random.default_rng(0)
    for _ in range(20):
        R = random_rotation(rng)
        t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.5, 2)])
        pts = rng.uniform(-0.05, 0.05, size=(50, 3))
        expected, _ = cv2.projectPoints(pts, cv2.Rodrigues(R)[0], t, K, None)
        np.testing.assert_allclose(project_points(pts, K, R, t), expected.reshape(-1, 2), atol=1e-9)


def test_principal_point_is_pixel_centre():
    # A point on the optical axis lands exactly on (cx, cy), and a point at
    # x = z / fx one pixel to the right.
    uv = project_points(np.array([[0, 0, 1.0], [1 / K[0, 0], 0, 1.0]]), K, np.eye(3), np.zeros(3))
    np.testing.assert_allclose(uv, [[K[0, 2], K[1, 2]], [K[0, 2] + 1, K[1, 2]]])


def test_gl_camera_pose_puts_the_object_in_front():
    R, t = rotation_about_axis([0, 1, 0], 0.3), np.array([0.02, -0.01, 0.8])
    pose = camera_pose_gl_in_obj(R, t)  # camera-to-world, GL axes, object at origin
    origin_in_gl_cam = invert_T(pose) @ np.array([0, 0, 0, 1.0])
    np.testing.assert_allclose(origin_in_gl_cam[:3], t * np.array([1, -1, -1]), atol=1e-12)
    np.testing.assert_allclose(T_GL_FROM_CV @ T_GL_FROM_CV, np.eye(4))


def test_look_at_points_the_optical_axis_at_the_object():
    rng = np.random.default_rng(1)
    for _ in range(50):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        R = look_at_R_cam_from_obj(d)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1.0)
        np.testing.assert_allclose(R[2], -d, atol=1e-12)  # camera z in object frame
        assert R[1] @ np.array([0, 0, 1.0]) <= 1e-12  # object's up is image-up (-y)
    R = look_at_R_cam_from_obj([0, 0, 1.0])  # straight above: a fallback up vector
    assert np.isclose(np.linalg.det(R), 1.0)


def test_pose_from_view_geometry():
    rng = np.random.default_rng(2)
    center = np.array([0.01, -0.02, 0.015])
    for _ in range(30):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        dist, inplane = rng.uniform(0.4, 1.5), rng.uniform(-180, 180)
        target = rng.uniform([100, 100], [540, 380])
        R, t = pose_from_view(d, inplane, dist, center, K, target)
        cam_center_obj = -R.T @ t
        np.testing.assert_allclose(cam_center_obj, center + dist * d, atol=1e-9)  # view kept
        np.testing.assert_allclose(project_points(center[None], K, R, t)[0], target, atol=1e-6)
        R0, t0 = pose_from_view(d, inplane, dist, center, K)
        np.testing.assert_allclose(project_points(center[None], K, R0, t0)[0], K[:2, 2], atol=1e-9)
        np.testing.assert_allclose(R0 @ center + t0, [0, 0, dist], atol=1e-12)


def test_rotation_helpers():
    a, b = np.array([1.0, 2, 3]), np.array([-2.0, 0.5, 1])
    R = rotation_between(a, b)
    np.testing.assert_allclose(R @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
    R = rotation_between(a, -a)
    np.testing.assert_allclose(R @ a, -a, atol=1e-12)
    np.testing.assert_allclose(rotation_about_axis([0, 0, 1], np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    T = make_T(R, [1, 2, 3])
    np.testing.assert_allclose(invert_T(T) @ T, np.eye(4), atol=1e-12)


def test_shift_K_and_boxes():
    pts = np.array([[0.01, 0.02, 0.7]])
    uv = project_points(pts, K, np.eye(3), np.zeros(3))
    uv2 = project_points(pts, shift_K(K, 100, 50), np.eye(3), np.zeros(3))
    np.testing.assert_allclose(uv2, uv - [100, 50])
    c = bbox_corners([0, 0, 0], [1, 2, 3])
    assert c.shape == (8, 3) and set(map(tuple, c)) == {(x, y, z) for x in (0, 1) for y in (0, 2) for z in (0, 3)}
    m = np.zeros((10, 12), bool)
    m[2:5, 3:9] = True
    assert pixel_extent(m) == [3, 2, 6, 3]  # m[y:y + h, x:x + w] holds it
    assert pixel_extent(np.zeros((3, 3), bool)) == [-1, -1, -1, -1]
    assert bop_bbox(m) == [3, 2, 5, 2]  # BOP: x_max - x_min, as bop_toolkit's misc.calc_2d_bbox
    one = np.zeros((4, 4), bool)
    one[1, 2] = True
    assert bop_bbox(one) == [2, 1, 0, 0]
    assert bop_bbox(np.zeros((3, 3), bool)) == [-1, -1, -1, -1]


def test_cross3_is_numpys_cross_bit_for_bit():
    from pvnet_data.geometry import cross3

    rng = np.random.default_rng(5)
    for _ in range(2000):
        a, b = rng.normal(size=3) * rng.uniform(1e-4, 1e4), rng.normal(size=3)
        assert np.array_equal(cross3(a, b), np.cross(a, b))
