"""Blending modes paste where the silhouette is, and only there (plus soft edges)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pvnet_data.generation.blending import motion_kernel, paste
from pvnet_data.placed import Placed


def ellipse(h, w):
    sil = np.zeros((h, w), np.uint8)
    cv2.ellipse(sil, (w // 2, h // 2), (w // 2 - 2, h // 2 - 3), 0, 0, 360, 1, -1)
    return sil.astype(bool)


@pytest.mark.parametrize("mode", ["none", "gaussian", "box", "motion"])
def test_alpha_modes(mode):
    canvas = np.full((120, 160, 3), 100, np.uint8)
    sil = ellipse(40, 50)
    rgb = np.full((40, 50, 3), 220, np.uint8)
    paste(canvas, Placed(rgb, 30, 20), sil, mode, np.random.default_rng(0))
    inner = cv2.erode(sil.astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)
    region = canvas[20:60, 30:80]
    assert np.all(region[inner] == 220)  # the object's inside is the object
    far = np.ones((120, 160), bool)
    far[10:70, 20:90] = False
    assert np.all(canvas[far] == 100)  # nothing beyond the edge spill
    edge = sil & ~inner
    if mode == "none":
        assert np.all(region[sil] == 220) and np.all(region[~sil] == 100)
    else:
        assert np.any((region[edge | ~sil] > 100) & (region[edge | ~sil] < 220))  # soft edges


def test_poisson_lands_where_the_silhouette_is():
    rng = np.random.default_rng(0)
    for h, w, x, y in [(31, 40, 100, 60), (30, 41, 5, 3), (21, 33, 0, 0), (40, 40, 280, 200)]:
        canvas = np.full((240, 320, 3), 128, np.uint8)
        sil = ellipse(h, w)
        rgb = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
        paste(canvas, Placed(rgb, x, y), sil, "poisson", rng)
        ys, xs = np.nonzero(sil)
        scores = {}
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                yy, xx = ys + y + dy, xs + x + dx
                ok = (yy >= 0) & (yy < 240) & (xx >= 0) & (xx < 320)
                a = canvas[yy[ok], xx[ok]].astype(float).ravel()
                b = rgb[ys[ok], xs[ok]].astype(float).ravel()
                scores[(dx, dy)] = np.corrcoef(a, b)[0, 1]
        assert max(scores, key=scores.get) == (0, 0), scores


def test_motion_kernel():
    k = motion_kernel(7, 0.0)
    assert k.shape == (7, 7) and k.sum() == pytest.approx(1.0)
    assert k[3].sum() > 0.9  # horizontal line
