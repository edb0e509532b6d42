"""Pasting an object's pixels onto an image, with the blending modes of
Cut, Paste and Learn (Dwibedi et al., ICCV 2017): none (binary), gaussian and
box (soft alpha edges), motion (linear motion blur) and poisson (OpenCV's
seamless cloning). Pure functions on numpy arrays; the stored masks stay the
objects' true silhouettes whatever the blending."""

from __future__ import annotations

import cv2
import numpy as np

from pvnet_data.placed import Placed, overlap

__all__ = ["PAD", "motion_kernel", "paste"]

#: Pixels of context kept around a pasted object, for blur kernels to spread into.
PAD = 8


def motion_kernel(length: int, angle_deg: float) -> np.ndarray:
    """A normalized (length, length) kernel: a line through the centre at ``angle_deg``."""
    k = np.zeros((length, length), np.float32)
    c = (length - 1) / 2.0
    dx, dy = np.cos(np.radians(angle_deg)) * c, np.sin(np.radians(angle_deg)) * c
    cv2.line(k, (int(round(16 * (c - dx))), int(round(16 * (c - dy)))),
             (int(round(16 * (c + dx))), int(round(16 * (c + dy)))), 1.0, 1, cv2.LINE_AA, shift=4)
    return k / k.sum()


def paste(canvas: np.ndarray, layer: Placed, silhouette: np.ndarray, mode: str, rng: np.random.Generator) -> dict:
    """Paste ``layer`` (an (h, w, 3) uint8 crop placed inside the canvas) where
    ``silhouette`` (h, w) bool is set onto ``canvas`` (H, W, 3) uint8, in
    place. Returns the mode's drawn parameters."""
    rgb, x, y = layer.crop, layer.x, layer.y
    h, w = silhouette.shape
    H, W = canvas.shape[:2]
    if not silhouette.any():
        return {"mode": mode}
    if mode == "poisson":
        return _poisson(canvas, rgb, silhouette, x, y)
    if mode == "none":  # a plain copy: what the float path below gives for it, bit for bit
        layer.draw_into(canvas, where=silhouette)
        return {"mode": mode}
    # Work on the patch grown by PAD pixels of context, inside the canvas.
    x0, y0 = max(0, x - PAD), max(0, y - PAD)
    x1, y1 = min(W, x + w + PAD), min(H, y + h + PAD)
    region = canvas[y0:y1, x0:x1].astype(np.float32)
    obj = np.zeros_like(region)
    sil = np.zeros(region.shape[:2], np.float32)
    sy, sx = slice(y - y0, y - y0 + h), slice(x - x0, x - x0 + w)
    sil[sy, sx] = silhouette
    sil8 = np.ascontiguousarray(silhouette, bool).view(np.uint8)  # 0 or 1
    obj[sy, sx] = rgb * cv2.merge((sil8, sil8, sil8))  # rgb off the silhouette zeroed, as rgb * silhouette
    params: dict = {"mode": mode}
    if mode == "gaussian":
        alpha = cv2.GaussianBlur(sil, (5, 5), 2.0)
        obj = cv2.GaussianBlur(obj, (5, 5), 2.0)
    elif mode == "box":
        alpha = cv2.blur(sil, (3, 3))
        obj = cv2.blur(obj, (3, 3))
    elif mode == "motion":
        length = int(rng.choice([3, 5, 7, 9]))
        angle = float(rng.uniform(0.0, 180.0))
        kernel = motion_kernel(length, angle)
        alpha = cv2.filter2D(sil, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        obj = cv2.filter2D(obj, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        params.update(length=length, angle_deg=angle)
    else:
        raise ValueError(f"unknown blending mode {mode!r}")
    # Blurred premultiplied colour over the background: soft edges without dark halos:
    # clip(obj + (1 - alpha) * region + 0.5, 0, 255) truncated to uint8, each
    # float32 operation as written, on arrays of one shape (numpy's broadcast of
    # a channel axis of 1 is several times slower) and in place.
    inv = 1.0 - alpha
    out = cv2.merge((inv, inv, inv))
    out *= region
    out += obj
    out += 0.5
    np.clip(out, 0, 255, out=out)
    canvas[y0:y1, x0:x1] = out.astype(np.uint8)
    return params


def _reflect(index: np.ndarray, size: int) -> np.ndarray:
    """OpenCV's BORDER_REFLECT (``fedcba|abcdef|fedcba``) of integer ``index``
    into [0, size): the pattern repeats every ``2 size``, mirrored in its second half."""
    j = np.mod(np.asarray(index, np.intp), 2 * size)
    return np.where(j < size, j, 2 * size - 1 - j)


def _poisson(canvas, rgb, silhouette, x, y) -> dict:
    """Seamless cloning, placed exactly: OpenCV centres the bounding box of the
    mask (less its one-pixel border) on the given point, so the point is chosen
    for the box to land where the silhouette belongs; the canvas is treated as
    padded by reflection, so that objects at its border clone too.

    ``cv2.seamlessClone`` reads and writes only the destination's window under
    that box (``dst(roi)``), so the destination handed to it is that window
    alone, cut from the reflected canvas: the pixels are those of cloning into
    the whole padded canvas, for a fraction of the copying."""
    h, w = silhouette.shape
    H, W = canvas.shape[:2]
    border = PAD + 2
    src = np.zeros((h + 2 * border, w + 2 * border, 3), np.uint8)
    src[border:border + h, border:border + w] = rgb
    mask = np.zeros(src.shape[:2], np.uint8)
    mask[border:border + h, border:border + w] = silhouette.astype(np.uint8) * 255
    mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))  # a pixel of context for the gradients
    bx, by, bw, bh = cv2.boundingRect(mask)
    # The box's top-left in the canvas (it may lie outside: reflected pixels are cloned into, then dropped).
    X, Y = x - border + bx, y - border + by
    if X >= 0 and Y >= 0 and X + bw <= W and Y + bh <= H:  # inside the canvas: no reflected pixel
        dst = canvas[Y:Y + bh, X:X + bw].copy()
    else:
        rows, cols = _reflect(np.arange(Y, Y + bh), H), _reflect(np.arange(X, X + bw), W)
        dst = np.ascontiguousarray(canvas[rows[:, None], cols[None, :]])
    out = cv2.seamlessClone(src, dst, mask, (bw // 2, bh // 2), cv2.NORMAL_CLONE)
    hit = overlap(X, Y, bw, bh, W, H)
    if hit is not None:
        canvas[hit[1]] = out[hit[0]]
    return {"mode": "poisson"}
