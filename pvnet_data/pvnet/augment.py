"""Online augmentation, applied consistently to image, mask and keypoints.

One affine map per sample does the geometry: an in-plane rotation about the
focus instance's centre, a scale (crop-and-resize), and the crop to the
training size, keeping the focus instance in view. The image is warped
bilinearly, the mask by nearest neighbour, and the keypoints by the same map
exactly. Colour jitter and blur change only the image. Pure numpy and OpenCV.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["crop_transform", "warp_points", "warp_sample", "color_jitter", "augment", "augment_stored"]


def crop_transform(rng: np.random.Generator, center: np.ndarray, box_size: float, out_hw: tuple[int, int],
                   scale_range=(1.0, 1.0), rotate_deg=(0.0, 0.0), rotate_p: float = 0.0) -> np.ndarray:
    """A (2, 3) affine map from source pixels to the ``out_hw`` crop: rotate about
    ``center``, scale by a factor from ``scale_range``, and place ``center`` at a
    random point that keeps a box of ``box_size`` (source pixels) around it in view
    where the crop is large enough.

    Args:
        rng: the random generator.
        center: the (2,) source pixel to rotate about and keep in view.
        box_size: the size of the box around ``center`` to keep in view.
        out_hw: the crop's ``(height, width)``.
        scale_range: the range of the scale factor.
        rotate_deg: the range of the rotation (degrees).
        rotate_p: the probability of rotating.

    Returns:
        The (2, 3) affine map.
    """
    H, W = out_hw
    angle = float(rng.uniform(*rotate_deg)) if rng.random() < rotate_p else 0.0
    s = float(rng.uniform(*scale_range))
    a = np.radians(angle)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]) * s
    half = min(0.5 * box_size * s, 0.5 * min(H, W))
    cx = rng.uniform(half, max(half, W - half)) if W > 2 * half else W / 2
    cy = rng.uniform(half, max(half, H - half)) if H > 2 * half else H / 2
    t = np.array([cx, cy]) - R @ np.asarray(center, np.float64)
    return np.concatenate([R, t[:, None]], 1)


def warp_points(M: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply the (2, 3) affine map to (N, 2) points."""
    return np.asarray(points, np.float64) @ M[:, :2].T + M[:, 2]


def warp_sample(M: np.ndarray, rgb: np.ndarray, mask: np.ndarray, out_hw: tuple[int, int]):
    """Warp image (bilinear) and mask (nearest) by M into ``out_hw``; pixels from
    outside the source are black and background.

    Returns:
        ``(rgb, mask)`` warped.
    """
    H, W = out_hw
    img = cv2.warpAffine(rgb, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    m = cv2.warpAffine(mask.astype(np.uint16), M, (W, H), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
    return img, m


def color_jitter(rng: np.random.Generator, rgb: np.ndarray, brightness: float, contrast: float,
                 saturation: float, hue: float) -> np.ndarray:
    """Random brightness, contrast, saturation and hue changes (torchvision's
    meaning: factors drawn from [1 - x, 1 + x], hue shift from [-hue, hue] turns).

    Args:
        rng: the random generator.
        rgb: the (H, W, 3) uint8 image.
        brightness, contrast, saturation: the factors' spread (0 for none).
        hue: the hue shift's spread in turns (0 for none).

    Returns:
        The jittered (H, W, 3) uint8 image.
    """
    img = rgb.astype(np.float32)
    if brightness > 0:
        img *= rng.uniform(1 - brightness, 1 + brightness)
    if contrast > 0:
        mean = img.mean()
        img = (img - mean) * rng.uniform(1 - contrast, 1 + contrast) + mean
    img = np.clip(img, 0, 255)
    if saturation > 0 or hue > 0:
        hsv = cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_RGB2HSV).astype(np.float32)
        if saturation > 0:
            hsv[..., 1] = np.clip(hsv[..., 1] * rng.uniform(1 - saturation, 1 + saturation), 0, 255)
        if hue > 0:
            hsv[..., 0] = (hsv[..., 0] + rng.uniform(-hue, hue) * 180.0) % 180.0
        img = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def _crop_map(rng, instances, image_hw, out_hw, spec, focus):
    """The sample's (2, 3) crop map; draws from ``rng`` in a fixed order."""
    if focus is None:
        focus = int(rng.integers(len(instances))) if instances else 0
    if instances and instances[focus]["bbox_visib"][2] >= 0:  # BOP's box: w = x_max - x_min
        x, y, w, h = instances[focus]["bbox_visib"]
        w, h = w + 1, h + 1
        center, size = np.array([x + w / 2.0, y + h / 2.0]), float(max(w, h))
    else:
        center, size = np.array([image_hw[1] / 2.0, image_hw[0] / 2.0]), 0.0
    if spec is None:
        return crop_transform(rng, center, size, out_hw)
    return crop_transform(rng, center, size, out_hw, spec.crop_scale, spec.rotate_deg, spec.rotate_p)


def _photometric(rng, img, spec):
    """Colour jitter and blur (after the warp), drawing from ``rng`` after the crop map."""
    if spec is not None:
        if rng.random() < spec.color_p:
            img = color_jitter(rng, img, *spec.color_jitter)
        if rng.random() < spec.blur_p:
            img = cv2.GaussianBlur(img, (0, 0), float(rng.uniform(*spec.blur_sigma)))
    return img


def augment(rng: np.random.Generator, sample: dict, keypoints: list[np.ndarray], out_hw, spec=None,
            focus: int | None = None):
    """Crop (and, with ``spec``, rotate, rescale, jitter, blur) a sample to
    ``out_hw``. Without ``spec`` the crop is deterministic in ``rng`` and unscaled.

    Args:
        rng: the random generator.
        sample: a data set sample (``rgb``, ``mask``, ``instances``).
        keypoints: (N, 2) pixel arrays to warp with the image.
        out_hw: the output ``(height, width)``.
        spec: an :class:`~pvnet_data.spec.AugmentSpec`, or None for the plain crop.
        focus: the instance to keep in view (default: one drawn from ``rng``).

    Returns:
        ``(rgb, mask, keypoints, M)``: keypoints warped like the pixels, and the
        (2, 3) affine map.
    """
    rgb, mask = sample["rgb"], sample["mask"]
    M = _crop_map(rng, sample["instances"], rgb.shape[:2], out_hw, spec, focus)
    img, m = warp_sample(M, rgb, mask, out_hw)
    kps = [warp_points(M, k) for k in keypoints]
    return _photometric(rng, img, spec), m, kps, M


def augment_stored(rng: np.random.Generator, bgr: np.ndarray, mask_crop: np.ndarray, mask_origin, instances,
                   keypoints: list[np.ndarray], out_hw, spec=None, focus: int | None = None):
    """:func:`augment` on a sample as stored, with the same result: the image
    still in OpenCV's BGR order (the channel swap is done on the small crop, not
    the whole image) and the mask as its crop at ``mask_origin`` (x, y) (only the
    crop is warped, not a whole-image mask).

    Returns:
        ``(rgb, mask, keypoints, M)`` as :func:`augment`.
    """
    H, W = out_hw
    M = _crop_map(rng, instances, bgr.shape[:2], out_hw, spec, focus)
    img = cv2.cvtColor(cv2.warpAffine(bgr, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT),
                       cv2.COLOR_BGR2RGB)
    # The whole-image warp samples the source at M^-1 x; shifting that inverse by
    # the crop's origin samples the crop at the same points.
    inv = cv2.invertAffineTransform(M)
    inv[:, 2] -= np.asarray(mask_origin, np.float64)
    m = cv2.warpAffine(np.ascontiguousarray(mask_crop, np.uint16), inv, (W, H),
                       flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT)
    kps = [warp_points(M, k) for k in keypoints]
    return _photometric(rng, img, spec), m, kps, M
