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


def _alpha_paste_by_formula(canvas, rgb, sil, x, y, mode, rng):
    """The soft modes written out as the formula, with fresh arrays at every step:
    ``clip(blur(obj) + (1 - blur(sil)) * background + 0.5, 0, 255)`` truncated,
    over the patch grown by PAD."""
    from pvnet_data.generation.blending import PAD
    h, w = sil.shape
    H, W = canvas.shape[:2]
    x0, y0, x1, y1 = max(0, x - PAD), max(0, y - PAD), min(W, x + w + PAD), min(H, y + h + PAD)
    region = canvas[y0:y1, x0:x1].astype(np.float32)
    obj = np.zeros_like(region)
    alpha = np.zeros(region.shape[:2], np.float32)
    alpha[y - y0:y - y0 + h, x - x0:x - x0 + w] = sil
    obj[y - y0:y - y0 + h, x - x0:x - x0 + w] = rgb * sil[..., None]
    if mode == "gaussian":
        alpha, obj = cv2.GaussianBlur(alpha, (5, 5), 2.0), cv2.GaussianBlur(obj, (5, 5), 2.0)
    elif mode == "box":
        alpha, obj = cv2.blur(alpha, (3, 3)), cv2.blur(obj, (3, 3))
    else:
        k = motion_kernel(int(rng.choice([3, 5, 7, 9])), float(rng.uniform(0.0, 180.0)))
        alpha = cv2.filter2D(alpha, -1, k, borderType=cv2.BORDER_CONSTANT)
        obj = cv2.filter2D(obj, -1, k, borderType=cv2.BORDER_CONSTANT)
    out = canvas.copy()
    out[y0:y1, x0:x1] = np.clip(obj + (1.0 - alpha[..., None]) * region + 0.5, 0, 255).astype(np.uint8)
    return out


@pytest.mark.parametrize("mode", ["gaussian", "box", "motion"])
@pytest.mark.parametrize("x,y", [(30, 20), (0, 0), (125, 95)])
def test_soft_modes_are_the_formula_bit_for_bit(mode, x, y):
    """The in-place arithmetic of paste gives the formula's bytes exactly, on
    random colours, at the canvas's corners too (the patch clipped)."""
    rng = np.random.default_rng(3)
    canvas = rng.integers(0, 256, (120, 160, 3)).astype(np.uint8)
    sil = ellipse(25, 35)
    rgb = rng.integers(0, 256, (25, 35, 3)).astype(np.uint8)
    expected = _alpha_paste_by_formula(canvas, rgb, sil, x, y, mode, np.random.default_rng(5))
    paste(canvas, Placed(rgb, x, y), sil, mode, np.random.default_rng(5))
    assert np.array_equal(canvas, expected)


def test_reflect_is_opencvs_border_reflect():
    """The canvas's reflected rows and columns are OpenCV's own BORDER_REFLECT,
    also more than one size away."""
    from pvnet_data.generation.blending import _reflect
    for size in (1, 2, 5, 240):
        index = np.arange(-3 * size - 4, 3 * size + 4)
        expected = [cv2.borderInterpolate(int(i), size, cv2.BORDER_REFLECT) for i in index]
        assert _reflect(index, size).tolist() == expected


@pytest.mark.parametrize("x,y", [(60, 40), (2, 50), (0, 0), (130, 95)])
def test_poisson_is_cloning_into_the_reflected_canvas(x, y):
    """Poisson pasting equals OpenCV's seamless cloning into the whole canvas
    padded by reflection, cropped back (the paste clones into the window under
    the mask's box only, sliced from the canvas inside it, reflected at its
    borders)."""
    from pvnet_data.generation.blending import PAD
    rng = np.random.default_rng(7)
    canvas = cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3)).astype(np.uint8), (7, 7), 3.0)
    sil = ellipse(25, 30)
    rgb = rng.integers(0, 256, (25, 30, 3)).astype(np.uint8)
    P, border = 48, PAD + 2
    padded = cv2.copyMakeBorder(canvas, P, P, P, P, cv2.BORDER_REFLECT)
    src = np.zeros((25 + 2 * border, 30 + 2 * border, 3), np.uint8)
    src[border:border + 25, border:border + 30] = rgb
    mask = np.zeros(src.shape[:2], np.uint8)
    mask[border:border + 25, border:border + 30] = sil * 255
    mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))
    bx, by, bw, bh = cv2.boundingRect(mask)
    centre = (x - border + bx + P + bw // 2, y - border + by + P + bh // 2)
    expected = cv2.seamlessClone(src, padded, mask, centre, cv2.NORMAL_CLONE)[P:P + 120, P:P + 160]
    paste(canvas, Placed(rgb, x, y), sil, "poisson", rng)
    assert np.array_equal(canvas, expected)
