"""Camera geometry as pure functions on numpy arrays.

Conventions, used everywhere in pvnet-data:

* Poses are object-to-camera, ``x_cam = R @ x_obj + t``, in metres, in the
  OpenCV camera frame (x right, y down, z forward). BOP calls them
  ``cam_R_m2c`` / ``cam_t_m2c``; here they are ``R_cam_from_obj``/``t_cam_from_obj``.
* Pixel (u, v) is the *centre* of column u, row v, as in OpenCV:
  ``s * [u, v, 1] = K @ x_cam``.
* OpenGL (pyrender) cameras look down -z with y up; the one conversion
  between the two frames lives here (:data:`T_GL_FROM_CV`).
"""

from __future__ import annotations

import numpy as np

#: Flips OpenCV camera axes (x right, y down, z forward) to OpenGL ones
#: (x right, y up, z backward); it is its own inverse.
T_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The (4, 4) homogeneous transform of rotation ``R`` (3, 3) and translation ``t`` (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.reshape(t, 3)
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid (4, 4) transform."""
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def transform_points(R: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``R @ p + t`` for each row of ``points`` (N, 3)."""
    return np.asarray(points, dtype=np.float64) @ np.asarray(R).T + np.reshape(t, (1, 3))


def project_points(points_obj: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) float64 of object points (N, 3) under pose (R, t) and intrinsics K.

    Points behind the camera still get coordinates (their depth is negative);
    callers that care test ``transform_points(...)[:, 2] > 0``.
    """
    p = transform_points(R, t, points_obj) @ np.asarray(K, dtype=np.float64).T
    return p[:, :2] / p[:, 2:3]


def camera_pose_gl_in_obj(R_cam_from_obj: np.ndarray, t_cam_from_obj: np.ndarray) -> np.ndarray:
    """The OpenGL camera pose (camera-to-world, 4x4) that pyrender wants, with the
    object placed at the world origin, for an OpenCV object-to-camera pose."""
    T_cv_cam_from_obj = make_T(R_cam_from_obj, t_cam_from_obj)
    return invert_T(T_GL_FROM_CV @ T_cv_cam_from_obj)


def rotation_about_axis(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: the (3, 3) rotation by ``angle_rad`` about unit ``axis``."""
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * Kx + (1 - np.cos(angle_rad)) * (Kx @ Kx)


def cross3(a, b) -> np.ndarray:
    """``np.cross`` of two float64 3-vectors, the same float operations in the
    same order (so the same bits), without its overhead for arrays of any
    shape. Inputs are taken as float64 (float32 ones would round differently)."""
    a0, a1, a2 = (float(v) for v in a)
    b0, b1, b2 = (float(v) for v in b)
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    a = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    b = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    axis = cross3(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = cross3(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else cross3(a, [0, 1.0, 0])
        return rotation_about_axis(perp, np.pi)
    return rotation_about_axis(axis / s, np.arctan2(s, c))


def look_at_R_cam_from_obj(direction_obj: np.ndarray, up_obj: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation of a camera placed along unit ``direction_obj`` from the object
    (in the object frame) looking back at the object, OpenCV axes.

    The camera's z axis points at the object; ``up_obj`` appears upwards in the
    image (-y). When ``direction_obj`` is parallel to ``up_obj`` the object's
    x axis is used as the image's up instead.
    """
    d = np.asarray(direction_obj, dtype=np.float64)
    d = d / np.linalg.norm(d)
    z = -d  # optical axis, in the object frame
    up = np.asarray(up_obj, dtype=np.float64)
    if np.linalg.norm(cross3(up, z)) < 1e-6:
        up = np.array([1.0, 0.0, 0.0])
    x = cross3(z, up)  # right = forward x up, with y pointing down
    x /= np.linalg.norm(x)
    y = cross3(z, x)
    # rows are camera axes expressed in the object frame
    return np.stack([x, y, z], axis=0)


def bbox_corners(minimum: np.ndarray, maximum: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) of an axis-aligned box, in the order
    (x, y, z) bits 000, 001, 010, 011, 100, 101, 110, 111 (z fastest)."""
    lo, hi = np.asarray(minimum, np.float64), np.asarray(maximum, np.float64)
    bits = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], dtype=bool)
    return np.where(bits, hi, lo)


#: Edges of the box from :func:`bbox_corners`, as pairs of corner indices.
BBOX_EDGES = ((0, 1), (0, 2), (1, 3), (2, 3), (4, 5), (4, 6), (5, 7), (6, 7),
              (0, 4), (1, 5), (2, 6), (3, 7))


def shift_K(K: np.ndarray, dx: float, dy: float) -> np.ndarray:
    """Intrinsics after cropping the image at offset (dx, dy): the pixel that was
    at (dx, dy) is at (0, 0) afterwards."""
    K2 = np.array(K, dtype=np.float64)
    K2[0, 2] -= dx
    K2[1, 2] -= dy
    return K2


def pixel_extent(mask: np.ndarray) -> list[int]:
    """``[x, y, w, h]`` of the smallest window holding the true pixels of ``mask``
    (``w`` and ``h`` count pixels: ``mask[y:y + h, x:x + w]`` holds them all);
    ``[-1, -1, -1, -1]`` if none."""
    rows, cols = np.any(mask, axis=1), np.any(mask, axis=0)
    if not rows.any():
        return [-1, -1, -1, -1]
    y0, y1 = int(np.argmax(rows)), len(rows) - int(np.argmax(rows[::-1]))
    x0, x1 = int(np.argmax(cols)), len(cols) - int(np.argmax(cols[::-1]))
    return [x0, y0, x1 - x0, y1 - y0]


def bop_bbox(mask: np.ndarray) -> list[int]:
    """The box of the true pixels of ``mask`` as BOP defines it
    (``bop_toolkit_lib.misc.calc_2d_bbox``): ``[x_min, y_min, x_max - x_min,
    y_max - y_min]``, so one pixel has w = h = 0; ``[-1, -1, -1, -1]`` if none."""
    x, y, w, h = pixel_extent(mask)
    return [x, y, w - 1, h - 1] if w > 0 else [-1, -1, -1, -1]


def bop_bbox_extent(bbox) -> list[int]:
    """The window ``[x, y, w, h]`` (w, h counting pixels) of a BOP box."""
    x, y, w, h = (int(v) for v in bbox)
    return [x, y, w + 1, h + 1] if w >= 0 else [-1, -1, -1, -1]
