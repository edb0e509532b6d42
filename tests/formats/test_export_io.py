"""What the BOP export writes depth with, without OpenGL: distance images
over a window of the image. (The image writer and the colour files a shard
stores as they are: test_common.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data.formats.bop_export import bop_visible, distance_image

from conftest import LINEMOD_K


def test_distance_image_is_the_distance_to_the_camera_centre_in_any_window():
    rng = np.random.default_rng(3)
    K = np.asarray(LINEMOD_K, np.float64) + [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]]  # as a corner-convention file
    depth = rng.uniform(300.0, 900.0, (480, 640)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.2] = 0.0
    whole = distance_image(depth, K)
    x0, y0, w, h = 417, 233, 61, 40
    window = distance_image(depth[y0:y0 + h, x0:x0 + w], K, x0, y0)
    assert np.array_equal(window, whole[y0:y0 + h, x0:x0 + w])  # the very numbers, not nearly
    # Ground truth another way: the back-projected point's norm, z |K^-1 (u, v, 1)|.
    for v, u in [(0, 0), (479, 639), (y0 + 7, x0 + 50), (100, 320)]:
        ray = np.linalg.solve(K, [u, v, 1.0])
        assert whole[v, u] == pytest.approx(depth[v, u] * np.linalg.norm(ray), rel=1e-12)
    # BOP's visibility: within 15 mm of the scene, or where the scene has no depth; never off the object.
    d_obj = np.array([[500.0, 500.0, 0.0, 500.0]])
    d_scene = np.array([[486.0, 484.0, 100.0, 0.0]])
    assert bop_visible(d_obj, d_scene).tolist() == [[True, False, False, True]]
