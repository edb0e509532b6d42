"""The one warp of a placed image, against maps whose result is known exactly."""

from __future__ import annotations

import cv2
import numpy as np

from pvnet_data.generation.warp import translation, warp_box, warp_placed
from pvnet_data.placed import Placed


def _pattern(h=7, w=9) -> np.ndarray:
    return (np.arange(h * w, dtype=np.float32).reshape(h, w) + 1.0)


def test_an_integer_shift_moves_every_pixel_exactly():
    src = Placed(_pattern(), 10, 20)
    shift = translation(5.0, -3.0)
    lo, hi, scale = warp_box(shift, src.x, src.y, src.width, src.height, affine=True)
    assert np.array_equal(scale, np.ones(4)) and tuple(lo) == (13, 15) and tuple(hi) == (25, 25)
    box = (int(lo[0]), int(lo[1]), int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1))
    for kw in ({"affine": True, "dst_from_src": shift}, {"dst_from_src": shift},
               {"src_from_dst": np.linalg.inv(shift)}):
        out = warp_placed(src, box, cv2.INTER_NEAREST, **kw)
        assert (out.x, out.y) == box[:2]
        # The pattern lands at (15, 17): the box's edges (half a pixel out, rounded out, plus one) spare two
        # pixels on each side, zeros there.
        np.testing.assert_array_equal(out.crop[2:9, 2:11], src.crop)
        assert out.crop.sum() == src.crop.sum()


def test_a_quarter_turn_about_a_pixel_centre_is_the_rotated_array():
    """Rotating by 90 degrees about pixel (cx, cy) (OpenCV's centres at integers)
    maps pixel (x, y) to (cx - (y - cy), cy + (x - cx)): np.rot90 of the crop."""
    src = Placed(_pattern(5, 8), 3, 4)
    cx, cy = 6.0, 6.0
    turn = translation(cx, cy) @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ translation(-cx, -cy)
    lo, hi, _ = warp_box(turn, src.x, src.y, src.width, src.height, affine=True)
    box = (int(lo[0]), int(lo[1]), int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1))
    out = warp_placed(src, box, cv2.INTER_NEAREST, affine=True, dst_from_src=turn).tightened()
    np.testing.assert_array_equal(out.crop, np.rot90(src.crop, k=-1))
    # The rotated source's top-left pixel (3, 4) lands at (cx - (4 - cy), cy + (3 - cx)) = (8, 3), the top right.
    assert (out.x + out.width - 1, out.y) == (8, 3)


def test_a_camera_turn_box_holds_every_mapped_pixel_and_flags_what_is_behind():
    K = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])
    a = np.radians(10.0)
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    H = K @ R @ np.linalg.inv(K)
    lo, hi, scale = warp_box(H, 30, 20, 25, 15)
    ys, xs = np.mgrid[20:35, 30:55]
    p = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)]) .T @ H.T
    uv = p[:, :2] / p[:, 2:]
    assert np.all(uv >= lo) and np.all(uv <= hi) and np.all(scale > 0)
    behind = K @ np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]) @ np.linalg.inv(K)  # a 90 degree turn
    assert np.any(warp_box(behind, 30, 20, 25, 15)[2] <= 0)
