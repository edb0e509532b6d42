"""Farthest point sampling of keypoints on an object's surface (PVNet, Sec. 3.2).

The set starts from the object centre and repeatedly adds the surface point
farthest from the set; the centre is appended as the last keypoint, so K
keypoints give K+1 rows.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SURFACE_SEED", "sample_surface", "farthest_point_sampling", "surface_keypoints"]

#: Fixed seed of the surface sampling: keypoints are a property of the model,
#: not of a data set's seed, so every data set of a model shares them.
SURFACE_SEED = 20190616


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = SURFACE_SEED) -> np.ndarray:
    """``count`` points (count, 3) uniform by area on the triangles, deterministic in ``seed``."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = areas.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError("the mesh has no surface area")
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(tri), size=count, p=areas / total)
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)  # uniform barycentric weights
    return np.einsum("nk,nkd->nd", w, tri[idx])


def farthest_point_sampling(points: np.ndarray, count: int, start: np.ndarray) -> np.ndarray:
    """Greedy FPS: ``count`` rows of ``points`` (N, 3), each the point farthest
    from ``start`` and from the points already picked. Ties go to the lowest index."""
    points = np.asarray(points, np.float64)
    if count > len(points):
        raise ValueError(f"cannot pick {count} keypoints from {len(points)} points")
    dist = np.linalg.norm(points - np.asarray(start, np.float64), axis=1)
    picked = np.empty((count, 3))
    for k in range(count):
        i = int(np.argmax(dist))
        picked[k] = points[i]
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=1))
    return picked


def surface_keypoints(vertices: np.ndarray, faces: np.ndarray, center: np.ndarray, count: int = 8,
                      surface_samples: int = 20000) -> np.ndarray:
    """The (count + 1, 3) keypoints of a mesh: FPS over its vertices and
    ``surface_samples`` area-uniform surface points, from ``center``; the
    centre is the last row."""
    candidates = np.concatenate([np.asarray(vertices, np.float64),
                                 sample_surface(vertices, faces, surface_samples)])
    fps = farthest_point_sampling(candidates, count, center)
    return np.concatenate([fps, np.reshape(center, (1, 3))])
