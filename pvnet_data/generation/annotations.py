"""Per-instance annotations, as BOP's ``scene_gt`` and ``scene_gt_info`` define them."""

from __future__ import annotations

import numpy as np

from pvnet_data.geometry import bbox_xywh, project_points


def instance_annotation(obj_id: int, R: np.ndarray, t: np.ndarray, K: np.ndarray, keypoints_3d: np.ndarray,
                        visible: np.ndarray, px_count_all: int, bbox_obj: list[int],
                        offset: tuple[int, int] = (0, 0)) -> dict:
    """The annotation of one instance.

    ``visible`` bool: its visible pixels, in the image or in a window of it
    whose top-left pixel is at ``offset`` (x, y) of the image; ``px_count_all``
    and ``bbox_obj`` (``[x, y, w, h]``, not clipped to the image) describe its
    whole silhouette, including what lies outside the image or is hidden.
    """
    px_visib = int(np.count_nonzero(visible))
    bx, by, bw, bh = bbox_xywh(visible)
    bbox_visib = [bx + offset[0], by + offset[1], bw, bh] if bw > 0 else [-1, -1, -1, -1]
    return {
        "obj_id": int(obj_id), "R": np.asarray(R, np.float64), "t": np.asarray(t, np.float64).reshape(3),
        "K": np.asarray(K, np.float64),
        "keypoints_2d": project_points(keypoints_3d, K, R, t),
        "px_count_all": int(px_count_all), "px_count_visib": px_visib,
        "visib_fract": float(px_visib / px_count_all) if px_count_all > 0 else 0.0,
        "bbox_obj": list(bbox_obj) if px_count_all > 0 else [-1, -1, -1, -1],
        "bbox_visib": bbox_visib,
    }


def projected_window(points: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                     margin: int = 2) -> tuple[int, int, int, int] | None:
    """The pixel window ``(x0, y0, w, h)`` that holds the projection of
    ``points`` (N, 3) (a model's convex hull vertices bound its whole
    silhouette) plus ``margin`` pixels; it may extend beyond the image. None
    when a point is at or behind the camera plane (the projection is unbounded)."""
    z = (np.asarray(points) @ np.asarray(R).T + np.reshape(t, (1, 3)))[:, 2]
    if np.any(z <= 1e-6):
        return None
    uv = project_points(points, K, R, t)
    lo = np.floor(uv.min(axis=0)).astype(int) - margin
    hi = np.ceil(uv.max(axis=0)).astype(int) + margin
    return int(lo[0]), int(lo[1]), int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)
