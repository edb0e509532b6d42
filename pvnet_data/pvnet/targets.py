"""Training targets: per-pixel unit vectors to each keypoint, and class labels.
Numpy (and OpenCV for boxes), computed after augmentation from the instance mask and the
instances' 2D keypoints (keypoints outside the image included)."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["vector_targets", "vector_targets_into", "class_labels"]


def vector_targets(mask: np.ndarray, keypoints_2d: list[np.ndarray]) -> np.ndarray:
    """``(K+1, 2, H, W)`` float32: at each pixel of instance i (``mask == i + 1``),
    the unit vector from the pixel centre to each of ``keypoints_2d[i]`` ((K+1, 2));
    zeros elsewhere."""
    H, W = mask.shape
    n_kp = len(keypoints_2d[0]) if keypoints_2d else 1
    out = np.zeros((n_kp, 2, H, W), np.float32)
    for i, kps in enumerate(keypoints_2d):
        ys, xs = np.nonzero(mask == i + 1)
        if len(xs) == 0:
            continue
        d = np.asarray(kps, np.float64)[:, None, :] - np.stack([xs, ys], 1)[None].astype(np.float64)  # (K+1, P, 2)
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        d = d / np.maximum(n, 1e-9)
        out[:, 0, ys, xs] = d[..., 0]
        out[:, 1, ys, xs] = d[..., 1]
    return out


def vector_targets_into(out: np.ndarray, mask: np.ndarray, keypoints_2d: list[np.ndarray]) -> np.ndarray:
    """:func:`vector_targets` written into ``out`` ((K+1, 2, H, W) float32, zeros
    on entry), computed in float32 only inside each instance's bounding box:
    equal to it within float32 rounding, several times faster."""
    for i, kps in enumerate(keypoints_2d):
        inside = (mask == i + 1).astype(np.uint8)
        x, y, w, h = cv2.boundingRect(inside)
        if w == 0:
            continue
        m = inside[y:y + h, x:x + w].astype(bool)
        kp = np.asarray(kps, np.float64)
        dx = (kp[:, 0, None] - np.arange(x, x + w, dtype=np.float64)).astype(np.float32)[:, None, :]  # (K+1, 1, w)
        dy = (kp[:, 1, None] - np.arange(y, y + h, dtype=np.float64)).astype(np.float32)[:, :, None]  # (K+1, h, 1)
        inv = 1.0 / np.maximum(np.sqrt(dx * dx + dy * dy), np.float32(1e-9))  # (K+1, h, w)
        box = out[:, :, y:y + h, x:x + w]
        np.copyto(box[:, 0], dx * inv, where=m)
        np.copyto(box[:, 1], dy * inv, where=m)
    return out


def class_labels(mask: np.ndarray, classes: list[int]) -> np.ndarray:
    """``(H, W)`` int64: 0 background, else 1 + the index of the instance's class;
    ``classes[i]`` is the class index (0-based) of instance i."""
    lut = np.zeros(len(classes) + 1, np.int64)
    lut[1:] = np.asarray(classes, np.int64) + 1
    return lut[mask.astype(np.int64)]
