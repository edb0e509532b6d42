"""PnP (pvnet_data.pvnet.pnp) recovers known poses; the uncertainty-driven PnP
beats EPnP under anisotropic noise; keypoints that fit no pose, and poses out
of view, give no pose. (The metrics' own tests are tests/test_metrics.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data import metrics
from pvnet_data.geometry import project_points, rotation_about_axis
from pvnet_data.pvnet.pnp import epnp, uncertainty_pnp, whitening

K = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])


def random_pose(rng):
    R = rotation_about_axis(rng.normal(size=3), rng.uniform(0, np.pi))
    t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.5, 1.2)])
    return R, t


def test_both_pnps_recover_exact_poses():
    rng = np.random.default_rng(0)
    for _ in range(20):
        X = rng.normal(size=(9, 3)) * 0.04
        R, t = random_pose(rng)
        x = project_points(X, K, R, t)
        for Re, te in (epnp(X, x, K), uncertainty_pnp(X, x, np.tile(np.eye(2), (9, 1, 1)), K)):
            assert metrics.rotation_error_deg(Re, R) < 1e-3
            assert metrics.translation_error(te, t) < 1e-6


def test_uncertainty_pnp_beats_epnp_under_anisotropic_noise():
    rng = np.random.default_rng(1)
    e_epnp, e_unc = [], []
    for _ in range(60):
        X = rng.normal(size=(9, 3)) * 0.04
        R, t = random_pose(rng)
        x = project_points(X, K, R, t)
        cov = np.empty((9, 2, 2))
        noisy = np.empty_like(x)
        for k in range(9):
            big = 8.0 if k % 3 else 0.3  # a third of the keypoints are sharp, the rest smeared along a line
            axis = rotation_about_axis([0, 0, 1], rng.uniform(0, np.pi))[:2, :2]
            S = axis @ np.diag([big ** 2, 0.3 ** 2]) @ axis.T
            cov[k] = S
            noisy[k] = x[k] + rng.multivariate_normal([0, 0], S)
        Ra, ta = epnp(X, noisy, K)
        Rb, tb = uncertainty_pnp(X, noisy, cov, K)
        e_epnp.append(metrics.add(Ra, ta, R, t, X))
        e_unc.append(metrics.add(Rb, tb, R, t, X))
    assert np.median(e_unc) < 0.6 * np.median(e_epnp), (np.median(e_unc), np.median(e_epnp))


def test_singular_covariances_are_handled():
    W = whitening(np.array([[[4.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 0.0]]]))
    assert np.all(np.isfinite(W))
    rng = np.random.default_rng(2)
    X = rng.normal(size=(9, 3)) * 0.04
    R, t = random_pose(rng)
    x = project_points(X, K, R, t)
    cov = np.zeros((9, 2, 2))  # all singular
    cov[3] = np.nan  # and one unknown
    Re, te = uncertainty_pnp(X, x, cov, K)
    assert metrics.rotation_error_deg(Re, R) < 1e-2


# Voted keypoints of a torus model on a cylinder's image (what a model gives for an object it never learnt):
# no pose fits them, and Levenberg-Marquardt ran off to t = 3e12 m, the "pose" behind an ADD of 4e33 mm.
NO_FIT_KP3 = [[0.05394, 0.01073, 0.0], [0.01073, 0.05394, 0.0], [-0.05394, 0.01073, 0.0], [-0.01073, -0.05394, 0.0],
              [0.03889, -0.03889, 0.0], [-0.03056, 0.04573, 0.0], [-0.04573, -0.03056, 0.0],
              [0.02423, 0.02423, 0.01386], [0.0, 0.0, 0.0]]
NO_FIT_MEAN = [[-1.5, -52.7], [-118.0, -137.1], [129.8, 76.0], [73.0, 126.9], [-0.4, 89.0], [21.4, 227.2],
               [-22.8, 23.9], [-107.0, 206.9], [125.5, 57.8]]
NO_FIT_COV = [[[2677567.8, 3343739.0], [3343739.0, 4201730.5]], [[560672.2, 546795.6], [546795.6, 565779.1]],
              [[1495254.5, 1215683.8], [1215683.6, 1046171.4]], [[171236.2, -551619.0], [-551618.9, 1979409.6]],
              [[95821.1, -20684.9], [-20684.9, 5918.3]], [[1999220.4, -3891980.0], [-3891980.0, 7656463.0]],
              [[493217.0, 100561.0], [100561.0, 22289.2]], [[277532.4, -425626.1], [-425626.1, 998395.8]],
              [[35118.0, 10558.4], [10558.4, 3277.4]]]
NO_FIT_K = [[143.1, 0.0, 80.3], [0.0, 143.4, 60.6], [0.0, 0.0, 1.0]]


def test_keypoints_that_fit_no_pose_give_no_pose_not_one_at_infinity():
    with pytest.raises(ValueError, match="ran off to .* m, where the object spans .* px: the keypoints fit no pose"):
        uncertainty_pnp(NO_FIT_KP3, NO_FIT_MEAN, NO_FIT_COV, NO_FIT_K)


def test_a_pose_out_of_view_is_no_pose():
    from pvnet_data.pvnet.pnp import checked_pose

    X = np.random.default_rng(2).normal(size=(9, 3)) * 0.04
    R = np.eye(3)
    R0, t0 = checked_pose(R, np.array([0.0, 0.0, 0.6]), X, K)  # in view: given back as it is
    assert np.array_equal(t0, [0.0, 0.0, 0.6]) and R0 is R
    with pytest.raises(ValueError, match="behind the camera"):
        checked_pose(R, np.array([0.0, 0.0, -0.6]), X, K)
    with pytest.raises(ValueError, match="not finite"):
        checked_pose(R, np.array([0.0, np.nan, 0.6]), X, K)
    with pytest.raises(ValueError, match="ran off to 1e\\+30 m"):
        checked_pose(R, np.array([0.0, 0.0, 1e30]), X, K)
