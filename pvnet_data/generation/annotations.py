"""Per-instance annotations, as BOP's ``scene_gt`` and ``scene_gt_info`` define them,
and per-keypoint flags (in the image, visible)."""

from __future__ import annotations

import numpy as np

from pvnet_data.geometry import project_points
from pvnet_data.placed import Placed
from pvnet_data.store.sample import Instance, Sample

__all__ = ["instance_annotation", "projected_window", "keypoint_flags", "add_keypoint_flags", "model_keypoints"]


def instance_annotation(obj_id: int, R: np.ndarray, t: np.ndarray, K: np.ndarray, keypoints_3d: np.ndarray,
                        visible: np.ndarray, px_count_all: int, bbox_obj: list[int],
                        offset: tuple[int, int] = (0, 0)) -> Instance:
    """The annotation of one instance.

    ``visible`` bool: its visible pixels, in the image or in a window of it
    whose top-left pixel is at ``offset`` (x, y) of the image; ``px_count_all``
    and ``bbox_obj`` (``[x, y, w, h]`` as BOP defines it, w = x_max - x_min, not
    clipped to the image) describe its whole silhouette, including what lies
    outside the image or is hidden.
    """
    px_visib = int(np.count_nonzero(visible))
    bbox_visib = Placed(visible, offset[0], offset[1]).bbox()
    return Instance(
        obj_id=int(obj_id), R=np.asarray(R, np.float64), t=np.asarray(t, np.float64).reshape(3),
        K=np.asarray(K, np.float64), keypoints_2d=project_points(keypoints_3d, K, R, t),
        visib_fract=float(px_visib / px_count_all) if px_count_all > 0 else 0.0,
        px_count_all=int(px_count_all), px_count_visib=px_visib,
        bbox_obj=list(bbox_obj) if px_count_all > 0 else [-1, -1, -1, -1], bbox_visib=bbox_visib)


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


def keypoint_flags(sample: Sample, keypoints_3d: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per instance, ``(in_image, visible)`` (K+1,) bool for its keypoints: in the
    image when the pixel holding the keypoint is; visible when, besides, that pixel
    shows this instance (its visible mask) and, where depth is stored, the depth
    there is the keypoint's own (within 2 mm + 1 % of its depth), which a keypoint
    hidden by the object itself or by another instance fails. ``keypoints_3d``
    maps obj_id to (K+1, 3); instances of unknown objects get all False."""
    H, W = sample.rgb.shape[:2]
    out = []
    for i, inst in enumerate(sample.instances):
        kp = np.asarray(inst.keypoints_2d, np.float64)
        px = np.floor(kp + 0.5).astype(np.int64)  # the pixel whose centre is nearest
        inside = np.all(np.isfinite(kp), 1) & (px[:, 0] >= 0) & (px[:, 1] >= 0) & (px[:, 0] < W) & (px[:, 1] < H)
        px = np.where(inside[:, None], px, 0)
        visible = inside & (sample.mask.value_at(px[:, 0], px[:, 1]) == i + 1)
        kp3 = keypoints_3d.get(inst.obj_id)
        if sample.depth is not None and kp3 is not None:
            z = (np.asarray(kp3) @ np.asarray(inst.R).T + np.asarray(inst.t))[:, 2]
            d = sample.depth.value_at(px[:, 0], px[:, 1]).astype(np.float64)
            visible &= np.abs(d - z) <= 0.002 + 0.01 * np.abs(z)
        elif kp3 is None:
            visible &= False
        out.append((inside, visible))
    return out


def add_keypoint_flags(sample: Sample, keypoints_3d: dict) -> Sample:
    """Set :func:`keypoint_flags` on each instance of ``sample`` (its
    ``keypoints_in_image`` and ``keypoints_visible``): the last step of every
    part's ``make_sample``. Returns ``sample``."""
    for inst, (inside, visible) in zip(sample.instances, keypoint_flags(sample, keypoints_3d)):
        inst.keypoints_in_image, inst.keypoints_visible = inside, visible
    return sample


def model_keypoints(models) -> dict:
    """obj_id -> (K+1, 3) keypoints of ``models`` (ObjectModel s), for :func:`add_keypoint_flags`."""
    return {m.info.obj_id: m.info.keypoints_3d for m in models}
