"""Warping a placed image by a homography: the one "warp a box" of the
library, used by the instance pool's turned camera (a perspective map) and by
cut instances (an affine map).

A map takes image pixels (OpenCV convention: pixel i's centre at i) of the
source to image pixels of the target. :func:`warp_box` bounds where a box of
source pixels lands; :func:`warp_placed` resamples a
:class:`~pvnet_data.placed.Placed` into such a box with OpenCV, the map
handed to it in the direction the caller has it exactly (OpenCV inverts a
forward map itself; a caller holding the exact inverse passes that instead),
so that no second inversion changes the pixels.
"""

from __future__ import annotations

import cv2
import numpy as np

from pvnet_data.placed import Placed

__all__ = ["translation", "warp_box", "warp_placed"]


def translation(x: float, y: float) -> np.ndarray:
    """The 3x3 map of pixels shifted by (x, y)."""
    return np.array([[1.0, 0.0, x], [0.0, 1.0, y], [0.0, 0.0, 1.0]])


def box_corners(x: int, y: int, w: int, h: int) -> np.ndarray:
    """(4, 3) homogeneous outer corners of the pixel box (x, y, w, h): its pixels'
    edges, half a pixel beyond their centres."""
    return np.array([[x - 0.5, y - 0.5, 1.0], [x + w - 0.5, y - 0.5, 1.0], [x - 0.5, y + h - 0.5, 1.0],
                     [x + w - 0.5, y + h - 0.5, 1.0]])


def warp_box(dst_from_src: np.ndarray, x: int, y: int, w: int, h: int,
             affine: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the source box (x, y, w, h) lands under ``dst_from_src``:
    ``(lo, hi, scale)``, the first and last target pixel (x, y) of a box that
    holds its image with a pixel to spare, and each corner's homogeneous scale
    (its new depth over its old, for a camera's turn; 1 for an affine map).
    The scales must be checked positive by the caller before ``lo``/``hi`` mean
    anything. ``affine``: the map's last row is (0, 0, 1) and is not divided by."""
    hom = box_corners(x, y, w, h) @ np.asarray(dst_from_src, np.float64).T
    if affine:
        uv = hom[:, :2]
    else:
        with np.errstate(divide="ignore", invalid="ignore"):  # a corner behind the camera: the caller refuses it
            uv = hom[:, :2] / hom[:, 2:]
    lo = np.floor(uv.min(axis=0)).astype(int) - 1
    hi = np.ceil(uv.max(axis=0)).astype(int) + 1
    return lo, hi, hom[:, 2]


def warp_placed(src: Placed, box: tuple[int, int, int, int], interpolation: int, *, affine: bool = False,
                dst_from_src: np.ndarray | None = None, src_from_dst: np.ndarray | None = None,
                border: int = cv2.BORDER_CONSTANT) -> Placed:
    """``src`` resampled into the target box ``(x, y, w, h)`` (a Placed at
    (x, y)): each target pixel takes the source value at its mapped position,
    by ``interpolation`` (``cv2.INTER_NEAREST`` for masks and depth,
    ``cv2.INTER_LINEAR`` for colour), 0 outside the source unless ``border``
    says otherwise. Give the map one way: ``dst_from_src`` (OpenCV inverts it)
    or ``src_from_dst``; ``affine`` when its last row is (0, 0, 1)."""
    x, y, w, h = box
    flags = interpolation
    if src_from_dst is not None:
        M = translation(-src.x, -src.y) @ np.asarray(src_from_dst, np.float64) @ translation(x, y)
        flags |= cv2.WARP_INVERSE_MAP
    else:
        M = translation(-x, -y) @ np.asarray(dst_from_src, np.float64) @ translation(src.x, src.y)
    crop = np.ascontiguousarray(src.crop)
    if affine:
        out = cv2.warpAffine(crop, M[:2], (w, h), flags=flags, borderMode=border)
    else:
        out = cv2.warpPerspective(crop, M, (w, h), flags=flags, borderMode=border, borderValue=0)
    return Placed(out, int(x), int(y), src.shape)
