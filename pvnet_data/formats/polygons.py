"""A visible mask as polygons, for the formats that carry outlines (COCO's
``segmentation`` as polygons, Ultralytics' segment labels).

Coordinates are COCO's: pixel (u, v) covers the square [u, u + 1) x [v, v + 1).
The outline is traced (``cv2.findContours``) on the mask enlarged twice, so
that each vertex lies a quarter pixel outside the centres of the mask's edge
pixels and a quarter pixel inside the true edge: every pixel centre of the mask
is inside the polygon and every other outside, as pycocotools' rasteriser
samples it; and truncated to integers (Ultralytics' ``cv2.fillPoly`` of its
labels) the vertices are the edge pixels themselves. Even a one-pixel piece
has four vertices.

Holes (another instance in front) cannot be a polygon of their own in either
format; each is joined to its outer outline by a cut of no width, traversed
there and back, so that even-odd filling (pycocotools, OpenCV) leaves it empty.
:func:`single_polygon` joins the pieces of a mask the same way, for formats
with one polygon per instance (Ultralytics).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["mask_polygons", "single_polygon", "polygon_area"]


def _nearest(a: np.ndarray, b: np.ndarray) -> tuple[int, int, float]:
    """The indices (i, j) of the pair of points a[i], b[j] closest in the
    chessboard distance (max of |dx|, |dy|: the pixels a drawn line between
    them covers, less one), and that distance."""
    best, where = np.inf, (0, 0)
    for start in range(0, len(a), 512):  # bounded memory for long outlines
        d = np.abs(a[start:start + 512, None, :] - b[None, :, :]).max(-1)
        k = int(np.argmin(d))
        if d.flat[k] < best:
            best, where = float(d.flat[k]), (start + k // d.shape[1], k % d.shape[1])
    return where[0], where[1], best


def _join(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """``outer`` with ``inner`` spliced in at their closest vertices: along
    outer to its vertex i, over to inner's vertex j, once round inner, back to
    j and to i, on along outer."""
    i, j, _ = _nearest(outer, inner)
    loop = np.concatenate([inner[j:], inner[:j + 1]])
    return np.concatenate([outer[:i + 1], loop, outer[i:]])


def _contours(mask: np.ndarray) -> list[tuple[np.ndarray, list[np.ndarray]]]:
    """Each outer outline of ``mask`` with its holes, as (N, 2) float arrays in
    COCO's coordinates."""
    big = np.repeat(np.repeat(np.ascontiguousarray(mask, np.uint8), 2, axis=0), 2, axis=1)
    contours, hierarchy = cv2.findContours(big, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hierarchy is None:
        return []
    # a pixel i of the enlarged mask covers [i / 2, i / 2 + 1 / 2): its centre is at i / 2 + 1 / 4
    points = [c.reshape(-1, 2).astype(np.float64) / 2.0 + 0.25 for c in contours]
    pieces: dict[int, tuple[np.ndarray, list]] = {}
    for k, (_, _, _, parent) in enumerate(hierarchy[0]):
        if parent < 0:
            pieces.setdefault(k, (points[k], []))
    for k, (_, _, _, parent) in enumerate(hierarchy[0]):
        if parent >= 0:
            pieces[parent][1].append(points[k])
    return [pieces[k] for k in sorted(pieces)]


def mask_polygons(mask: np.ndarray) -> list[np.ndarray]:
    """The outlines of the true pixels of ``mask`` (H, W), one (N, 2) array of
    (x, y) vertices per piece, its holes joined in (module docstring); an
    empty list for an empty mask."""
    out = []
    for outer, holes in _contours(np.asarray(mask) != 0):
        for hole in holes:
            outer = _join(outer, hole)
        out.append(outer)
    return out


def single_polygon(polygons: list[np.ndarray]) -> tuple[np.ndarray, int]:
    """The pieces of :func:`mask_polygons` as one polygon, and how many were
    left out. The largest piece comes first; then, nearest first, each piece
    is joined to what is joined so far by a cut at their closest vertices. A
    filler that draws edges (Ultralytics' ``cv2.fillPoly``) paints a cut's
    pixels, so a piece smaller (in pixels) than the cut it would need is left
    out: it would add more wrong pixels than right ones."""
    if not polygons:
        raise ValueError("no polygon to join")
    rest = sorted(polygons, key=polygon_area, reverse=True)
    joined, rest, dropped = rest[0], rest[1:], 0
    while rest:
        gaps = [_gap(joined, piece) for piece in rest]
        k = int(np.argmin(gaps))
        piece = rest.pop(k)
        if polygon_area(piece) + 1.0 < gaps[k]:  # its area, about its pixels less its rim's half
            dropped += 1
            continue
        joined = _join(joined, piece)
    return joined, dropped


def _gap(a: np.ndarray, b: np.ndarray) -> float:
    return _nearest(a, b)[2]


def polygon_area(polygon: np.ndarray) -> float:
    """The signed shoelace area of an (N, 2) polygon, absolute value."""
    x, y = polygon[:, 0], polygon[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) / 2.0)
