"""Training targets: per-pixel unit vectors to each keypoint, and class labels,
computed after augmentation from the instance mask and the instances' 2D
keypoints (keypoints outside the image included): per sample in numpy (the
reference, and the data set's ``__getitem__``), and per batch in torch on the
batch's device (what the trainer uses)."""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["vector_targets", "class_labels", "vector_field", "batch_targets"]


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


def class_labels(mask: np.ndarray, classes: list[int]) -> np.ndarray:
    """``(H, W)`` int64: 0 background, else 1 + the index of the instance's class;
    ``classes[i]`` is the class index (0-based) of instance i."""
    lut = np.zeros(len(classes) + 1, np.int64)
    lut[1:] = np.asarray(classes, np.int64) + 1
    return lut[mask.astype(np.int64)]


def vector_field(mask: torch.Tensor, instance_keypoints: torch.Tensor) -> torch.Tensor:
    """:func:`vector_targets` for a batch, in torch, on the tensors' device:
    ``mask`` (B, H, W) integer (0 background, i + 1 instance i) and
    ``instance_keypoints`` (B, I, K+1, 2) (float64; rows past a sample's
    instances may be NaN) give (B, K+1, 2, H, W) float32, computed at the
    object pixels only (zeros elsewhere). The offsets are taken in float64 and
    the rest in float32."""
    B, H, W = mask.shape
    K1 = instance_keypoints.shape[2]
    dev = mask.device
    flat = mask.reshape(B, H * W).to(torch.int64)
    b, p = flat.nonzero(as_tuple=True)  # the object pixels only
    kp = instance_keypoints.to(dev, torch.float64)[b, flat[b, p] - 1]  # (P, K+1, 2): each pixel's instance's
    dx = (kp[..., 0] - (p % W).to(torch.float64)[:, None]).to(torch.float32)  # (P, K+1)
    dy = (kp[..., 1] - torch.div(p, W, rounding_mode="floor").to(torch.float64)[:, None]).to(torch.float32)
    inv = 1.0 / torch.sqrt(dx * dx + dy * dy).clamp_min(1e-9)
    out = torch.zeros(B, K1, 2, H * W, dtype=torch.float32, device=dev)
    out[b, :, :, p] = torch.stack([dx * inv, dy * inv], -1)  # (P, K+1, 2) into the pixels' columns
    return out.reshape(B, K1, 2, H, W)


def batch_targets(batch: dict, device) -> dict:
    """What the loss and validation need from a loader batch, on ``device``:
    ``label`` and ``mask`` (B, H, W) int64 and ``vertex`` (B, K+1, 2, H, W) float32
    (:func:`vector_field`), made there rather than carried from the workers."""
    mask = batch["mask"].to(device, non_blocking=True).to(torch.int64)
    return {"label": batch["label"].to(device, non_blocking=True).to(torch.int64), "mask": mask,
            "vertex": vector_field(mask, batch["instance_keypoints"].to(device, non_blocking=True))}
