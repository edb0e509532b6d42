"""The Cycles backend's own helpers (renderers/cycles_renderer.py), without
Blender or OpenGL: the film's premultiplied colour made straight sRGB inside
the mask, the worker's cropped answer put back in the frame, the silhouette
check's limit; and the settings that reach the worker are the spec's."""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data.errors import PvnetDataError
from pvnet_data.renderers.cycles_renderer import (MAX_DISAGREEMENT, BlenderProcess, _straight_srgb, _uncrop,
                                                  check_silhouette)
from pvnet_data.spec.cycles import CyclesSpec

#: Linear values and their sRGB bytes, from the standard's formula (IEC 61966-2-1).
LINEAR_TO_BYTE = {0.0: 0, 0.2158605: 128, 0.5: 188, 1.0: 255}


def test_the_film_is_divided_by_its_coverage_inside_the_mask_only():
    h, w = 4, 5
    mask = np.zeros((h, w), bool)
    mask[1:3, 1:4] = True
    rgba = np.zeros((h, w, 4), np.float32)
    straight = np.array([0.2158605, 0.5, 1.0])
    for (y, x), alpha in zip(np.argwhere(mask), (1.0, 0.5, 0.25, 0.75, 0.1, 1.0)):
        rgba[y, x, :3] = straight * alpha  # Cycles' film is premultiplied: an edge pixel is partly background
        rgba[y, x, 3] = alpha
    rgba[0, 0] = (0.5, 0.5, 0.5, 1.0)  # drawn outside the mask: not ours
    rgba[2, 3] = (0.0, 0.0, 0.0, 0.0)  # inside the mask, but nothing drawn: black, not a division by zero
    out = _straight_srgb(rgba, mask)
    assert out.dtype == np.uint8 and out.shape == (h, w, 3)
    want = [LINEAR_TO_BYTE[0.2158605], LINEAR_TO_BYTE[0.5], LINEAR_TO_BYTE[1.0]]
    for y, x in np.argwhere(mask):
        np.testing.assert_array_equal(out[y, x], [0, 0, 0] if (y, x) == (2, 3) else want)
    assert not out[~mask].any()


def test_the_cropped_answer_lands_where_its_box_says():
    rng = np.random.default_rng(1)
    crop_rgba = rng.random((2, 3, 4)).astype(np.float32)
    crop_index = rng.integers(0, 3, (2, 3)).astype(np.int32)
    rgba, index = _uncrop({"box": np.array([4, 1, 7, 3]), "rgba": crop_rgba, "index": crop_index}, 5, 8)
    assert rgba.shape == (5, 8, 4) and index.shape == (5, 8)
    np.testing.assert_array_equal(rgba[1:3, 4:7], crop_rgba)
    np.testing.assert_array_equal(index[1:3, 4:7], crop_index)
    outside = np.ones((5, 8), bool)
    outside[1:3, 4:7] = False
    assert not rgba[outside].any() and not index[outside].any()
    empty = _uncrop({"box": np.zeros(4, np.int64), "rgba": np.zeros((0, 0, 4), np.float32),
                     "index": np.zeros((0, 0), np.int32)}, 5, 8)
    assert not empty[0].any() and not empty[1].any()  # nothing drawn


def test_the_silhouette_check_allows_a_few_pixels_and_one_percent():
    mask = np.zeros((40, 50), bool)
    mask[5:25, 5:45] = True  # 800 pixels: 4 + 8 may differ
    assert MAX_DISAGREEMENT == (4, 0.01)
    index = mask.copy()
    assert check_silhouette(index, mask, "object 1") == 0
    index.flat[np.flatnonzero(mask)[:12]] = False  # 12 pixels lost: at the limit
    assert check_silhouette(index, mask, "object 1") == 12
    index[30, 0] = True  # one more, outside: over it
    with pytest.raises(PvnetDataError, match=r"silhouette of object 1 differs .* in 13 pixels \(at most 12 expected\)"):
        check_silhouette(index, mask, "object 1")
    with pytest.raises(PvnetDataError, match="in 5 pixels"):
        check_silhouette(np.ones((1, 5), bool), np.zeros((1, 5), bool), "scene instance 0")


def test_the_worker_process_waits_for_its_first_request():
    """Made with the spec's settings, and started only by a call (none here: no Blender needed)."""
    settings = CyclesSpec(samples=3, threads=2)
    process = BlenderProcess(settings)
    assert process.settings is settings and process.pid is None and process.script.name == "cycles_worker.py"
    process.close()  # closing one never started does nothing
