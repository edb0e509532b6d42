"""The paper's metrics (pvnet_data.metrics) against values worked out by hand
for known poses, or by brute force: ADD, ADD-S, the 2D projection error, the
rotation and translation errors, the accuracies and the AUC."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pvnet_data import metrics
from pvnet_data.geometry import rotation_about_axis

K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])
A = 0.03  #: half the side of a cube, metres
CUBE = np.array([[x, y, z] for x in (-A, A) for y in (-A, A) for z in (-A, A)])
QUARTER_Z = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # (x, y, z) -> (-y, x, z)
T = np.array([0.01, -0.02, 0.7])


def test_add_of_a_quarter_turn_of_a_cube_is_twice_its_half_side():
    """Turned a quarter about z, a corner (x, y, z) goes to (-y, x, z): a distance
    sqrt((x + y)^2 + (y - x)^2) = sqrt(2 (x^2 + y^2)) = 2a for every corner."""
    assert metrics.add(QUARTER_Z, T, np.eye(3), T, CUBE) == pytest.approx(2 * A)
    assert metrics.add(np.eye(3), T + [0.003, -0.004, 0.0], np.eye(3), T, CUBE) == pytest.approx(0.005)  # 3-4-5
    assert metrics.add(QUARTER_Z, T, QUARTER_Z, T, CUBE) == 0.0


def test_adds_of_a_symmetry_is_zero_and_otherwise_the_brute_force_nearest_distance():
    # The cube is its own image under a quarter turn: every point lands on another.
    assert metrics.adds(QUARTER_Z, T, np.eye(3), T, CUBE) == pytest.approx(0.0, abs=1e-12)
    assert metrics.add_or_adds(QUARTER_Z, T, np.eye(3), T, CUBE, symmetric=True) == pytest.approx(0.0, abs=1e-12)
    assert metrics.add_or_adds(QUARTER_Z, T, np.eye(3), T, CUBE, symmetric=False) == pytest.approx(2 * A)
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(300, 3)) * 0.05
    R_est, t_est = rotation_about_axis([1, 2, 3], 0.3), T + [0.01, 0.0, 0.02]
    est, gt = pts @ R_est.T + t_est, pts @ np.eye(3).T + T
    brute = np.sqrt(((gt[:, None, :] - est[None, :, :]) ** 2).sum(-1)).min(1).mean()
    assert metrics.adds(R_est, t_est, np.eye(3), T, pts) == pytest.approx(brute, rel=1e-9)
    assert metrics.adds(R_est, t_est, np.eye(3), T, pts) < metrics.add(R_est, t_est, np.eye(3), T, pts)


def test_proj2d_is_the_pixel_shift_a_pinhole_gives():
    """A point at depth z moved sideways by dx moves fx dx / z pixels; a point
    (r, 0, 0) turned half about the optical axis lands 2 fx r / z away."""
    origin = np.zeros((1, 3))
    assert metrics.proj2d(np.eye(3), [0.002, 0, 0.5], np.eye(3), [0, 0, 0.5], K, origin) == pytest.approx(
        K[0, 0] * 0.002 / 0.5)
    assert metrics.proj2d(np.eye(3), [0, 0.002, 0.5], np.eye(3), [0, 0, 0.5], K, origin) == pytest.approx(
        K[1, 1] * 0.002 / 0.5)
    half = rotation_about_axis([0, 0, 1], math.pi)
    r = np.array([[0.05, 0.0, 0.0]])
    assert metrics.proj2d(half, [0, 0, 0.8], np.eye(3), [0, 0, 0.8], K, r) == pytest.approx(2 * K[0, 0] * 0.05 / 0.8)


@pytest.mark.parametrize("degrees", [0.0, 5.0, 30.0, 90.0, 179.0])
def test_the_rotation_error_is_the_angle_turned(degrees):
    R = rotation_about_axis([1, 2, 3], 0.7)
    turned = R @ rotation_about_axis([0.3, -1, 0.2], math.radians(degrees))
    assert metrics.rotation_error_deg(turned, R) == pytest.approx(degrees, abs=1e-5)
    assert metrics.translation_error([1.0, 2.0, 2.0], [0.0, 0.0, 0.0]) == pytest.approx(3.0)


def test_accuracies_count_a_missing_pose_as_a_failure():
    assert metrics.accuracy([0.1, 0.3, np.nan, 0.2], 0.25) == 0.5
    assert math.isnan(metrics.accuracy([], 0.25))
    assert metrics.accuracy([0.1, 0.3], [0.05, 0.5]) == 0.5  # a threshold per error
    # 10 % of each object's diameter: 0.005 < 0.01, 0.02 >= 0.01, NaN fails.
    assert metrics.add_accuracy([0.005, 0.02, np.nan], [0.1, 0.1, 0.1]) == pytest.approx(1 / 3)
    assert metrics.cm_degree_accuracy([0.01, 0.06, 0.01, np.nan], [1.0, 1.0, 6.0, 1.0]) == 0.25


@pytest.mark.parametrize("errors, area", [
    ([0.0, 0.0], 1.0), ([0.05], 0.5), ([0.02, 0.06], (0.8 + 0.4) / 2), ([0.2, np.nan], 0.0),
])
def test_the_auc_of_errors_is_one_minus_their_mean_share_of_the_range(errors, area):
    """The accuracy curve of one error e steps from 0 to 1 at e: its area over
    [0, m], divided by m, is 1 - e / m (0 beyond m), and the AUC of several is the mean."""
    assert metrics.auc(errors, 0.1) == pytest.approx(area, abs=2e-3)
    thresholds, acc = metrics.accuracy_curve(errors, 0.1, steps=10)
    assert np.allclose(thresholds, np.linspace(0, 0.1, 11))
    assert np.allclose(acc, [np.mean([e < th for e in np.nan_to_num(errors, nan=np.inf)]) for th in thresholds])


def test_mask_iou_is_shared_pixels_over_all_pixels():
    assert metrics.mask_iou(np.eye(4, dtype=bool), np.ones((4, 4), bool)) == 0.25
    a = np.zeros((5, 5), bool)
    a[:2] = True  # 10 pixels
    b = np.zeros((5, 5), bool)
    b[1:4] = True  # 15 pixels, 5 of them shared
    assert metrics.mask_iou(a, b) == pytest.approx(5 / 20)
    assert metrics.mask_iou(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == 1.0  # nothing to find, nothing found
