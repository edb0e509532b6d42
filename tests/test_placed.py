"""The placed image: clipping, tightening and the one plain paste."""

from __future__ import annotations

import numpy as np

from pvnet_data.placed import Placed


def test_tightened_is_tight_of_the_whole_image():
    rng = np.random.default_rng(1)
    for _ in range(50):
        crop = (rng.random((9, 11)) > 0.85).astype(np.uint16) * rng.integers(1, 5, (9, 11)).astype(np.uint16)
        placed = Placed(crop, int(rng.integers(0, 20)), int(rng.integers(0, 20)), (40, 40))
        a, b = placed.tightened(), Placed.tight(placed.full())
        assert (a.x, a.y) == (b.x, b.y) and np.array_equal(a.crop, b.crop) and a.crop.dtype == b.crop.dtype
    empty = Placed(np.zeros((3, 4), np.float32), 7, 8, (40, 40)).tightened()
    assert (empty.x, empty.y, empty.crop.shape) == (0, 0, (1, 1))


def test_draw_into_copies_where_asked_and_clips_at_the_window():
    crop = np.arange(1, 13, dtype=np.uint8).reshape(3, 4)
    where = crop % 2 == 0
    window = np.zeros((5, 5), np.uint8)
    Placed(crop, 3, 1).draw_into(window, where=where)  # reaches past the window's right edge
    expected = np.zeros((5, 5), np.uint8)
    expected[1:4, 3:5] = np.where(where[:, :2], crop[:, :2], 0)
    np.testing.assert_array_equal(window, expected)
    Placed(crop, 3, 1).draw_into(window)  # no mask: the whole crop
    np.testing.assert_array_equal(window[1:4, 3:5], crop[:, :2])
    offset = np.zeros((3, 4), np.uint8)  # a window whose top-left pixel is (3, 1): the crop exactly
    Placed(crop, 3, 1).draw_into(offset, 3, 1, where=where)
    np.testing.assert_array_equal(offset, np.where(where, crop, 0))
