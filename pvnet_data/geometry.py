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

__all__ = ["T_GL_FROM_CV", "make_T", "invert_T", "transform_points", "project_points", "camera_pose_gl_in_obj",
           "rotation_about_axis", "cross3", "rotation_between", "look_at_R_cam_from_obj", "bbox_corners", "BBOX_EDGES",
           "shift_K", "pixel_extent", "bop_bbox", "bop_bbox_extent", "object_coordinates",
           "raycast_object_coordinates"]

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


def object_coordinates(depth: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                       x0: int = 0, y0: int = 0) -> np.ndarray:
    """(h, w, 3) float64: the point in the object frame (metres) that each pixel
    of ``depth`` (z along the optical axis, metres; 0 where nothing is) sees,
    ``R^T (z K^-1 [u, v, 1]^T - t)`` at the pixel's centre (u, v) (integers,
    OpenCV), zeros where the depth is 0. ``depth`` may be a window of the
    image with its top-left pixel at (x0, y0): each pixel's point depends on its
    own depth and coordinates alone."""
    depth = np.asarray(depth, np.float64)
    h, w = depth.shape
    vv, uu = np.mgrid[y0:y0 + h, x0:x0 + w].astype(np.float64)
    pix = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
    cam = depth[..., None] * (pix @ np.linalg.inv(np.asarray(K, np.float64)).T)
    obj = (cam - np.asarray(t, np.float64)) @ np.asarray(R, np.float64)  # rows: R^T (x - t)
    obj[depth == 0] = 0.0
    return obj


def raycast_object_coordinates(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, R: np.ndarray,
                               t: np.ndarray, width: int, height: int,
                               max_pairs: int = 1 << 21) -> tuple[np.ndarray, np.ndarray]:
    """Ray casting of a mesh at (R, t) under K, exact and without OpenGL: for
    every pixel centre (integers, OpenCV) of a ``width`` x ``height`` image,
    the first surface point its ray meets. Returns ``(hit, xyz)``: (H, W) bool
    and (H, W, 3) float64 object coordinates (metres; zeros where nothing is
    hit), each point interpolated on its triangle, so on the mesh itself.

    Each triangle in front of the camera (every vertex at z > 0) is tested
    (Moeller-Trumbore, float64) against the pixel centres inside its projected
    box only; a triangle reaching behind the camera is tested against every
    pixel. ``max_pairs`` bounds the (pixel, triangle) pairs held at once."""
    V = np.asarray(vertices, np.float64)
    F = np.asarray(faces, np.int64)
    K = np.asarray(K, np.float64)
    R, t = np.asarray(R, np.float64), np.asarray(t, np.float64)
    tri_obj = V[F]  # (n, 3, 3)
    tri = tri_obj @ R.T + t  # camera frame
    z = tri[..., 2]
    front = np.all(z > 0, axis=1)
    proj = tri @ K.T
    uv = proj[..., :2] / np.where(front[:, None], z, 1.0)[..., None]
    lo = np.where(front[:, None], np.ceil(uv.min(axis=1)), 0).astype(np.int64)
    hi = np.where(front[:, None], np.floor(uv.max(axis=1)), [width - 1, height - 1]).astype(np.int64)
    lo, hi = np.maximum(lo, 0), np.minimum(hi, [width - 1, height - 1])
    nu, nv = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0), np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    counts = nu * nv
    best = np.full(height * width, np.inf)
    best_tri = np.full(height * width, -1, np.int64)
    best_bary = np.zeros((height * width, 2))
    Kinv = np.linalg.inv(K)
    order = np.nonzero(counts)[0]
    start = 0
    while start < len(order):
        stop = start + max(1, int(np.searchsorted(np.cumsum(counts[order[start:]]), max_pairs)))
        idx = order[start:stop]
        start = stop
        reps = counts[idx]
        which = np.repeat(idx, reps)
        k = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
        u = lo[which, 0] + k % nu[which]
        v = lo[which, 1] + k // nu[which]
        d = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64) @ Kinv.T
        _nearest_hits(tri[which], d, which, v * width + u, best, best_tri, best_bary)
    hit = best_tri >= 0
    xyz = np.zeros((height * width, 3))
    b = best_bary[hit]
    corners = tri_obj[best_tri[hit]]
    xyz[hit] = (1 - b[:, :1] - b[:, 1:]) * corners[:, 0] + b[:, :1] * corners[:, 1] + b[:, 1:] * corners[:, 2]
    return hit.reshape(height, width), xyz.reshape(height, width, 3)


def _nearest_hits(tri, d, which, pixel, best, best_tri, best_bary) -> None:
    """Moeller-Trumbore of rays from the origin along ``d`` against ``tri``
    (pairs), keeping in ``best*`` each pixel's nearest hit (ties: the lowest
    triangle, as the pairs come in triangle order)."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-18
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = -tri[:, 0]
    b1 = np.einsum("ij,ij->i", s, p) * inv
    q = np.cross(s, e1)
    b2 = np.einsum("ij,ij->i", d, q) * inv
    dist = np.einsum("ij,ij->i", e2, q) * inv
    ok &= (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (dist > 0)
    pixel, dist, which, b1, b2 = pixel[ok], dist[ok], which[ok], b1[ok], b2[ok]
    order = np.lexsort((which, dist, pixel))  # per pixel, nearest first
    pixel, dist, which, b1, b2 = pixel[order], dist[order], which[order], b1[order], b2[order]
    first = np.ones(len(pixel), bool)
    first[1:] = pixel[1:] != pixel[:-1]
    pixel, dist, which, b1, b2 = pixel[first], dist[first], which[first], b1[first], b2[first]
    closer = dist < best[pixel]
    pixel = pixel[closer]
    best[pixel], best_tri[pixel] = dist[closer], which[closer]
    best_bary[pixel] = np.stack([b1[closer], b2[closer]], axis=1)
