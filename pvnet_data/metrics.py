"""The paper's metrics, as pure functions on numpy arrays (metres, pixels).

``add`` and ``adds`` follow BOP's ``pose_error.add``/``adi``; ``proj2d`` is the
2D projection error; accuracies and the ADD(-S) AUC (YCB-Video style, 0 to 10 cm)
aggregate them.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pvnet_data.geometry import project_points, transform_points

__all__ = ["add", "adds", "add_or_adds", "proj2d", "rotation_error_deg", "translation_error", "accuracy",
           "add_accuracy", "cm_degree_accuracy", "accuracy_curve", "auc", "mask_iou"]


def add(R_est, t_est, R_gt, t_gt, points) -> float:
    """ADD: mean distance between the model points under the two poses (metres).

    Args:
        R_est, t_est: the estimated object-to-camera pose ((3, 3), (3,) metres).
        R_gt, t_gt: the ground-truth pose.
        points: (N, 3) model points in the object frame, metres.
    """
    return float(np.linalg.norm(transform_points(R_est, t_est, points) - transform_points(R_gt, t_gt, points),
                                axis=1).mean())


def adds(R_est, t_est, R_gt, t_gt, points) -> float:
    """ADD-S: mean over the ground-truth-posed points of the distance to the nearest
    estimate-posed point (for symmetric objects), metres.

    Args:
        R_est, t_est: the estimated object-to-camera pose ((3, 3), (3,) metres).
        R_gt, t_gt: the ground-truth pose.
        points: (N, 3) model points in the object frame, metres.
    """
    est = transform_points(R_est, t_est, points)
    gt = transform_points(R_gt, t_gt, points)
    d, _ = cKDTree(est).query(gt, k=1)
    return float(d.mean())


def add_or_adds(R_est, t_est, R_gt, t_gt, points, symmetric: bool) -> float:
    """ADD-S for a symmetric object, ADD otherwise (the paper's ADD(-S)).

    Args:
        R_est, t_est: the estimated object-to-camera pose ((3, 3), (3,) metres).
        R_gt, t_gt: the ground-truth pose.
        points: (N, 3) model points in the object frame, metres.
        symmetric: whether the object is symmetric.
    """
    return (adds if symmetric else add)(R_est, t_est, R_gt, t_gt, points)


def proj2d(R_est, t_est, R_gt, t_gt, K, points) -> float:
    """Mean distance in pixels between the model points projected with the two poses.

    Args:
        R_est, t_est: the estimated object-to-camera pose ((3, 3), (3,) metres).
        R_gt, t_gt: the ground-truth pose.
        points: (N, 3) model points in the object frame, metres.
        K: (3, 3) intrinsics.
    """
    return float(np.linalg.norm(project_points(points, K, R_est, t_est) - project_points(points, K, R_gt, t_gt),
                                axis=1).mean())


def rotation_error_deg(R_est, R_gt) -> float:
    c = (np.trace(np.asarray(R_est) @ np.asarray(R_gt).T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def translation_error(t_est, t_gt) -> float:
    return float(np.linalg.norm(np.reshape(t_est, 3) - np.reshape(t_gt, 3)))


def accuracy(errors, threshold) -> float:
    """Share of ``errors`` below ``threshold`` (a number or one per error); NaN errors
    (no pose found) count as failures."""
    e = np.asarray(errors, np.float64)
    if e.size == 0:
        return float("nan")
    return float(np.mean(np.nan_to_num(e, nan=np.inf) < np.asarray(threshold, np.float64)))


def add_accuracy(errors, diameters, fraction: float = 0.1) -> float:
    """ADD(-S) accuracy: error below ``fraction`` of the object's diameter."""
    return accuracy(errors, fraction * np.asarray(diameters, np.float64))


def cm_degree_accuracy(t_errors, r_errors_deg, cm: float = 5.0, degrees: float = 5.0) -> float:
    t = np.nan_to_num(np.asarray(t_errors, np.float64), nan=np.inf)
    r = np.nan_to_num(np.asarray(r_errors_deg, np.float64), nan=np.inf)
    return float(np.mean((t < cm / 100.0) & (r < degrees))) if t.size else float("nan")


def accuracy_curve(errors, max_threshold: float, steps: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    thresholds = np.linspace(0.0, max_threshold, steps + 1)
    e = np.nan_to_num(np.asarray(errors, np.float64), nan=np.inf)
    return thresholds, (e[None, :] < thresholds[:, None]).mean(1) if e.size else np.full_like(thresholds, np.nan)


def auc(errors, max_threshold: float = 0.1, steps: int = 1000) -> float:
    """Area under the accuracy-threshold curve from 0 to ``max_threshold`` (0.1 m,
    as for YCB-Video), normalized to [0, 1]."""
    thresholds, acc = accuracy_curve(errors, max_threshold, steps)
    return float(np.trapezoid(acc, thresholds) / max_threshold)


def mask_iou(pred, gt) -> float:
    pred, gt = np.asarray(pred, bool), np.asarray(gt, bool)
    union = np.count_nonzero(pred | gt)
    return float(np.count_nonzero(pred & gt) / union) if union else 1.0
