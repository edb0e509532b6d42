"""Online augmentation (pvnet_data.pvnet.augment), pure numpy and OpenCV (no
torch): pixels, mask and keypoints move alike (a bright dot drawn at the
keypoint is found where the keypoint goes), the crop keeps the focus box in
view, the stored-sample path gives what the whole-image path gives, and colour
changes leave the geometry and grey alone."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pvnet_data.pvnet.augment import augment, augment_stored, color_jitter, crop_transform, warp_points
from pvnet_data.spec import AugmentSpec


def test_augmentation_moves_pixels_and_keypoints_alike():
    rng = np.random.default_rng(0)
    spec = AugmentSpec(rotate_p=1.0, rotate_deg=(-40, 40), color_p=0.0, blur_p=0.0)
    for seed in range(10):
        rgb = np.zeros((120, 160, 3), np.uint8)
        mask = np.zeros((120, 160), np.uint16)
        mask[40:80, 50:100] = 1
        kp = rng.uniform([55, 45], [95, 75])
        ix, iy = int(round(kp[0])), int(round(kp[1]))
        rgb[iy - 1:iy + 2, ix - 1:ix + 2] = 255  # a bright dot at the keypoint
        kp = np.array([[ix, iy]], float)
        sample = {"rgb": rgb, "mask": mask, "instances": [{"bbox_visib": [50, 40, 50, 40]}]}
        img, m, kps, M = augment(np.random.default_rng(seed), sample, [kp], (64, 64), spec)
        gray = img.astype(float).sum(-1)
        if gray.max() < 200:
            continue
        yy, xx = np.nonzero(gray > 0.5 * gray.max())
        w = gray[yy, xx]
        np.testing.assert_allclose([np.sum(xx * w) / w.sum(), np.sum(yy * w) / w.sum()], kps[0][0], atol=0.6)
        np.testing.assert_allclose(kps[0], warp_points(M, kp))
        assert m[int(round(kps[0][0][1])), int(round(kps[0][0][0]))] == 1  # the mask moved with it


def test_warp_points_is_the_affine_map_opencv_applies():
    M = np.array([[0.8, -0.3, 12.0], [0.25, 1.1, -4.0]])
    pts = np.random.default_rng(1).uniform(-50, 200, (20, 2))
    np.testing.assert_allclose(warp_points(M, pts), cv2.transform(pts[:, None, :], M)[:, 0], atol=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_the_plain_crop_is_a_shift_that_keeps_the_box_in_view(seed):
    center, box = np.array([300.0, 200.0]), 40.0
    M = crop_transform(np.random.default_rng(seed), center, box, (64, 96))
    np.testing.assert_array_equal(M[:, :2], np.eye(2))  # no rotation, no scale
    x, y = warp_points(M, center[None])[0]
    assert 20.0 <= x <= 96 - 20.0 and 20.0 <= y <= 64 - 20.0  # the whole box inside the crop
    # A box larger than the crop: as much of it in view as fits, half the short side each way.
    M = crop_transform(np.random.default_rng(seed), center, 400.0, (64, 96))
    x, y = warp_points(M, center[None])[0]
    assert y == 32.0 and 32.0 <= x <= 64.0


def test_the_stored_sample_path_gives_what_the_whole_image_path_gives():
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    mask = np.zeros((120, 160), np.uint16)
    mask[30:90, 40:110] = 1
    mask[50:70, 60:80] = 2
    instances = [{"bbox_visib": [40, 30, 69, 59]}, {"bbox_visib": [60, 50, 19, 19]}]
    kps = [np.array([[45.0, 35.0], [100.5, 80.25]])]
    spec = AugmentSpec(rotate_p=1.0, color_p=1.0, blur_p=1.0)
    for seed in range(4):
        a = augment(np.random.default_rng(seed), {"rgb": rgb, "mask": mask, "instances": instances}, kps, (64, 64),
                    spec)
        b = augment_stored(np.random.default_rng(seed), np.ascontiguousarray(rgb[..., ::-1]), mask[30:90, 40:110],
                           (40, 30), instances, kps, (64, 64), spec)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
        np.testing.assert_array_equal(a[2][0], b[2][0])
        np.testing.assert_array_equal(a[3], b[3])


def test_no_jitter_changes_nothing_and_hue_leaves_grey_grey():
    rgb = np.random.default_rng(3).integers(0, 256, (8, 8, 3), dtype=np.uint8)
    np.testing.assert_array_equal(color_jitter(np.random.default_rng(0), rgb, 0, 0, 0, 0), rgb)
    grey = np.repeat(np.arange(0, 256, 4, dtype=np.uint8).reshape(8, 8, 1), 3, axis=2)
    out = color_jitter(np.random.default_rng(0), grey, 0.0, 0.0, 0.5, 0.5)
    assert np.array_equal(out[..., 0], out[..., 1]) and np.array_equal(out[..., 1], out[..., 2])
