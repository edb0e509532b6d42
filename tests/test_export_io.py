"""What the exports are written with, without OpenGL: BOP's distance images
over a window of the image, and the checked, threaded image writer."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pvnet_data import DatasetError
from pvnet_data.formats.bop import bop_visible, distance_image
from pvnet_data.formats.common import ImageWriter, write_image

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


def test_image_writer_writes_everything_and_names_the_file_it_cannot_write(tmp_path):
    images = [np.full((20, 30), k, np.uint8) for k in range(40)]
    with ImageWriter(threads=3, pending=4) as writer:
        for k, image in enumerate(images):
            writer.write(tmp_path / f"{k}.png", image)
    for k, image in enumerate(images):
        assert np.array_equal(cv2.imread(str(tmp_path / f"{k}.png"), cv2.IMREAD_UNCHANGED), image)
    missing = tmp_path / "no such folder" / "a.png"
    with pytest.raises(DatasetError, match="no such folder/a.png.*cannot be written"):
        write_image(missing, images[0])
    with pytest.raises(DatasetError, match="a.png"):  # raised by a later write, or on leaving the block
        with ImageWriter(threads=2) as writer:
            writer.write(missing, images[0])
            writer.write(tmp_path / "b.png", images[1])
    with pytest.raises(DatasetError, match="a.png"):  # by close, when no later write saw it
        writer = ImageWriter(threads=1)
        writer.write(missing, images[0])
        writer.close()
    with pytest.raises(DatasetError, match="cannot be written"):
        write_image(tmp_path / "c.unknown-extension", images[0])
