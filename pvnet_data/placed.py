"""An image placed at an offset: the one type for every array that covers a
window of a larger image (a rendered tile, a boxed mask or depth, a pasted
layer, a whole silhouette that reaches beyond the image).

``Placed(crop, x, y, shape)`` is ``crop`` with its top-left pixel at column
``x``, row ``y`` of an image of ``shape`` (H, W) (or of no fixed size when
``shape`` is None), zero everywhere else. ``x`` and ``y`` may be negative and
the crop may reach past the image: :meth:`inside` keeps the part within it.
All the clipping arithmetic lives in :func:`overlap`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pvnet_data.geometry import bop_bbox, pixel_extent

__all__ = ["Placed", "overlap"]


def overlap(x: int, y: int, w: int, h: int, width: int, height: int) -> tuple[tuple[slice, slice],
                                                                               tuple[slice, slice]] | None:
    """Where a ``w`` x ``h`` window at (x, y) meets a ``width`` x ``height``
    image: ``(window_slices, image_slices)`` (row, column slices into each), or
    None when they do not meet."""
    x0, y0 = max(0, x), max(0, y)
    x1, y1 = min(width, x + w), min(height, y + h)
    if x1 <= x0 or y1 <= y0:
        return None
    return (slice(y0 - y, y1 - y), slice(x0 - x, x1 - x)), (slice(y0, y1), slice(x0, x1))


@dataclass(frozen=True)
class Placed:
    """``crop`` with its top-left pixel at (x, y) of an image of ``shape``."""

    crop: np.ndarray
    x: int
    y: int
    shape: tuple | None = None

    @classmethod
    def tight(cls, image) -> "Placed":
        """``image`` as a Placed tight around its non-zero pixels (at least 1x1);
        a Placed is returned as it is."""
        if isinstance(image, Placed):
            return image
        image = np.asarray(image)
        x, y, w, h = pixel_extent(image != 0)
        if w <= 0:
            x, y, w, h = 0, 0, 1, 1
        return cls(image[y:y + h, x:x + w], x, y, image.shape)

    def tightened(self) -> "Placed":
        """The same image, its crop cut down to the box of its non-zero pixels;
        with none, a 1x1 zero crop at (0, 0) (what :meth:`tight` gives for an
        empty image)."""
        x, y, w, h = pixel_extent(self.crop != 0 if self.crop.ndim == 2 else np.any(self.crop != 0, axis=2))
        if w <= 0:
            return Placed(np.zeros((1, 1) + self.crop.shape[2:], self.crop.dtype), 0, 0, self.shape)
        return Placed(self.crop[y:y + h, x:x + w], self.x + x, self.y + y, self.shape)

    @property
    def height(self) -> int:
        return int(self.crop.shape[0])

    @property
    def width(self) -> int:
        return int(self.crop.shape[1])

    @property
    def count(self) -> int:
        """Non-zero pixels of the crop (inside the image or not)."""
        return int(np.count_nonzero(self.crop))

    def bbox(self, dx: int = 0, dy: int = 0) -> list[int]:
        """The box of the non-zero pixels as BOP defines it (w = x_max - x_min), in
        the image, or in a window of it whose top-left pixel is (dx, dy);
        ``[-1, -1, -1, -1]`` when there are none."""
        bx, by, bw, bh = bop_bbox(self.crop)
        return [bx + self.x - dx, by + self.y - dy, bw, bh] if bw >= 0 else [-1, -1, -1, -1]

    def full(self) -> np.ndarray:
        """The whole image of ``shape``, zero outside the crop."""
        out = np.zeros(tuple(self.shape) + self.crop.shape[2:], self.crop.dtype)
        hit = overlap(self.x, self.y, self.width, self.height, self.shape[1], self.shape[0])
        if hit is not None:
            out[hit[1]] = self.crop[hit[0]]
        return out

    def inside(self, width: int, height: int) -> "Placed":
        """The part of the crop within a ``width`` x ``height`` image (empty, at
        the nearest edge, where none is)."""
        x0, y0 = min(max(0, self.x), width), min(max(0, self.y), height)
        x1, y1 = max(min(width, self.x + self.width), x0), max(min(height, self.y + self.height), y0)
        return Placed(self.crop[y0 - self.y:y1 - self.y, x0 - self.x:x1 - self.x], x0, y0, (height, width))

    def draw_into(self, window: np.ndarray, x: int = 0, y: int = 0, where: np.ndarray | None = None) -> None:
        """Copy the crop into ``window``, an array whose top-left pixel is at
        (x, y) of the same image, where they meet: the whole crop, or only its
        pixels where ``where`` (bool, the crop's shape) is set. The one plain
        paste (:func:`pvnet_data.generation.blending.paste` blends)."""
        hit = overlap(self.x - x, self.y - y, self.width, self.height, window.shape[1], window.shape[0])
        if hit is None:
            return
        if where is None:
            window[hit[1]] = self.crop[hit[0]]
        else:
            keep = where[hit[0]]
            window[hit[1]][keep] = self.crop[hit[0]][keep]

    def region(self, image: np.ndarray) -> np.ndarray:
        """The view of ``image`` under the crop (the crop must lie inside it)."""
        return image[self.y:self.y + self.height, self.x:self.x + self.width]

    def value_at(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Values at integer image pixels (0 outside the crop)."""
        cx, cy = xs - self.x, ys - self.y
        ok = (cx >= 0) & (cy >= 0) & (cx < self.width) & (cy < self.height)
        out = np.zeros(len(xs), self.crop.dtype)
        out[ok] = self.crop[cy[ok], cx[ok]]
        return out
