"""The sRGB transfer curve, both ways, on numpy arrays: what the backends
share to turn linear light into image bytes and photos into light."""

from __future__ import annotations

import numpy as np

__all__ = ["linear_to_srgb8", "srgb_to_linear"]


def srgb_to_linear(image: np.ndarray) -> np.ndarray:
    """uint8 sRGB (..., 3 or 4) to linear floats in [0, 1] (its colour channels)."""
    c = np.asarray(image, np.float64)[..., :3] / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear floats (clipped to [0, 1]) to uint8 sRGB, rounded to nearest:
    what Blender's ``Standard`` view transform writes."""
    c = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)
    return np.rint(s * 255.0).astype(np.uint8)
