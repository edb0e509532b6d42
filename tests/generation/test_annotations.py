"""Per-instance annotations (pvnet_data.generation.annotations), pure numpy:
BOP's fields against values worked out by hand (the pinhole projection of
known points, boxes as w = x_max - x_min, the visible share), the window a
hull projects into, and keypoint flags (in the image, visible: on this
instance's pixels at the keypoint's own depth)."""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data.generation.annotations import (add_keypoint_flags, instance_annotation, keypoint_flags,
                                               projected_window)
from pvnet_data.placed import Placed
from pvnet_data.store.sample import Instance, Sample

K = np.array([[100.0, 0.0, 40.0], [0.0, 100.0, 30.0], [0.0, 0.0, 1.0]])
T = np.array([0.0, 0.0, 1.0])  # one metre in front of the camera, not turned


def test_an_instances_fields_are_bops():
    visible = np.zeros((6, 8), bool)
    visible[2:5, 3:7] = True  # 12 pixels, x 3..6, y 2..4 of a window at (10, 20) of the image
    kp3 = np.array([[0.1, 0.0, 0.0], [0.0, -0.2, 1.0], [0.0, 0.0, 0.0]])
    inst = instance_annotation(5, np.eye(3), T, K, kp3, visible, px_count_all=48, bbox_obj=[9, 19, 10, 8],
                               offset=(10, 20))
    # u = fx x / z + cx: (0.1, 0, 1) -> (50, 30); (0, -0.2, 2) -> (40, 20); the origin -> (40, 30).
    np.testing.assert_allclose(inst.keypoints_2d, [[50.0, 30.0], [40.0, 20.0], [40.0, 30.0]])
    assert (inst.obj_id, inst.px_count_all, inst.px_count_visib, inst.visib_fract) == (5, 48, 12, 0.25)
    assert inst.bbox_visib == [13, 22, 3, 2] and inst.bbox_obj == [9, 19, 10, 8]
    np.testing.assert_array_equal(inst.t, T)


def test_an_instance_with_no_silhouette_has_empty_boxes():
    inst = instance_annotation(1, np.eye(3), T, K, np.zeros((1, 3)), np.zeros((4, 4), bool), 0, [0, 0, 0, 0])
    assert inst.visib_fract == 0.0 and inst.bbox_obj == [-1, -1, -1, -1] and inst.bbox_visib == [-1, -1, -1, -1]


def test_the_window_holds_the_projection_and_its_margin():
    cube = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (-0.05, 0.05)])
    # The near face (z = 0.95) projects widest: u = 40 +- 100 * 0.05 / 0.95 = 34.74 .. 45.26, v = 24.74 .. 35.26:
    # pixels floor(34.74) = 34 to ceil(45.26) = 46, 13 of them.
    assert projected_window(cube, K, np.eye(3), T, margin=0) == (34, 24, 13, 13)
    assert projected_window(cube, K, np.eye(3), T, margin=2) == (32, 22, 17, 17)
    assert projected_window(cube, K, np.eye(3), np.array([0.0, 0.0, 0.03])) is None  # a corner behind the camera


def _sample(depth_at_kp: float):
    """One instance over the left half of an 8x6 image, its keypoints at pixels
    (1, 2) (on it), (6, 2) (in the image, off it) and (9, 2) (outside); depth 1 m
    on the instance except ``depth_at_kp`` at (1, 2). Its keypoints lie at z = 0
    of the object, 1 m in front of the camera."""
    mask = np.zeros((6, 8), np.uint16)
    mask[:, :4] = 1
    depth = np.where(mask > 0, 1.0, 0.0).astype(np.float32)
    depth[2, 1] = depth_at_kp
    inst = Instance(obj_id=1, R=np.eye(3), t=T, K=K, keypoints_2d=np.array([[1.2, 1.8], [6.0, 2.4], [9.0, 2.0]]),
                    visib_fract=1.0, px_count_all=24, px_count_visib=24, bbox_obj=[0, 0, 3, 5], bbox_visib=[0, 0, 3, 5])
    rgb = np.zeros((6, 8, 3), np.uint8)
    sample = Sample(0, "render", rgb, K, Placed(mask, 0, 0, (6, 8)), Placed(depth, 0, 0, (6, 8)), [inst])
    return sample, np.zeros((3, 3))


def test_keypoints_are_in_the_image_and_visible_where_their_pixel_shows_them():
    sample, kp3 = _sample(depth_at_kp=1.0)
    ((inside, visible),) = keypoint_flags(sample, {1: kp3})
    np.testing.assert_array_equal(inside, [True, True, False])  # the pixel whose centre is nearest
    np.testing.assert_array_equal(visible, [True, False, False])
    ((_, visible),) = keypoint_flags(sample, {})  # an object of unknown keypoints: none visible
    np.testing.assert_array_equal(visible, [False, False, False])
    sample.depth = None  # a source without depth: the mask alone decides
    ((_, visible),) = keypoint_flags(sample, {1: kp3})
    np.testing.assert_array_equal(visible, [True, False, False])


@pytest.mark.parametrize("depth, seen", [(1.0, True), (1.0 + 0.011, True), (1.0 + 0.013, False), (0.9, False)])
def test_a_keypoint_is_hidden_where_the_depth_is_not_its_own(depth, seen):
    """Within 2 mm + 1 % of the keypoint's depth (1 m: 12 mm) it is visible; a
    nearer surface (another instance in front) or a farther one hides it."""
    sample, kp3 = _sample(depth_at_kp=depth)
    add_keypoint_flags(sample, {1: kp3})
    assert bool(sample.instances[0].keypoints_visible[0]) is seen
    assert sample.instances[0].keypoints_in_image.tolist() == [True, True, False]
