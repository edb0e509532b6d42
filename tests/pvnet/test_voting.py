"""RANSAC voting against synthetic vector fields with known keypoints."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="voting runs in torch (the train extra)")

from pvnet_data.pvnet.voting import instance_masks, ransac_vote, vote  # noqa: E402

pytestmark = pytest.mark.torch


def synthetic_field(kps, mask, noise_rad, outliers, rng):
    H, W = mask.shape
    yy, xx = np.mgrid[0:H, 0:W]
    field = np.zeros((len(kps), 2, H, W), np.float32)
    for k, (u, v) in enumerate(kps):
        ang = np.arctan2(v - yy, u - xx) + rng.normal(0, noise_rad, (H, W))
        bad = rng.random((H, W)) < outliers
        ang[bad] = rng.uniform(-np.pi, np.pi, bad.sum())
        field[k, 0], field[k, 1] = np.cos(ang), np.sin(ang)
    return field


def blob(H=240, W=320, cx=160, cy=120, rx=50, ry=40):
    yy, xx = np.mgrid[0:H, 0:W]
    return (xx - cx) ** 2 / rx ** 2 + (yy - cy) ** 2 / ry ** 2 < 1


def test_recovers_keypoints_with_noise_and_outliers_also_outside_the_image():
    rng = np.random.default_rng(0)
    mask = blob(cx=290, cy=40)  # near the top-right corner
    kps = np.array([[300.0, 30.0], [330.0, -20.0], [250.0, 70.0], [345.0, 60.0], [290.0, 40.0]])  # two outside
    field = synthetic_field(kps, mask, 0.01, 0.3, rng)
    r = ransac_vote(mask, torch.from_numpy(field), seed=1)
    err = np.linalg.norm(r.winner.numpy() - kps, axis=1)
    assert err.max() < 1.0, err
    mean, cov = vote(mask, field, seed=1)
    assert mean.shape == (5, 2) and cov.shape == (5, 2, 2)
    np.testing.assert_allclose(mean, r.mean.numpy(), atol=1e-4)
    assert np.all(np.linalg.eigvalsh(cov) >= -1e-6)  # covariances are positive semi-definite


def test_covariance_grows_with_noise():
    mask = blob()
    kps = np.array([[170.0, 110.0], [120.0, 150.0], [200.0, 90.0]])
    traces = []
    for noise in (0.005, 0.02, 0.06):
        field = synthetic_field(kps, mask, noise, 0.1, np.random.default_rng(3))
        _, cov = vote(mask, field, seed=0)
        traces.append(np.trace(cov, axis1=1, axis2=2))
    traces = np.array(traces)
    assert np.all(traces[1] > traces[0]) and np.all(traces[2] > traces[1]), traces


def test_fresh_hypotheses_each_round_and_reproducible():
    mask = blob()
    field = synthetic_field(np.array([[150.0, 100.0]]), mask, 0.02, 0.5, np.random.default_rng(1))
    a = ransac_vote(mask, field, seed=5, min_rounds=3, max_rounds=3)
    b = ransac_vote(mask, field, seed=5, min_rounds=3, max_rounds=3)
    torch.testing.assert_close(a.winner, b.winner)
    assert a.rounds == 3


def test_degenerate_inputs_give_no_garbage():
    empty = np.zeros((20, 20), bool)
    r = ransac_vote(empty, np.zeros((2, 2, 20, 20), np.float32))
    assert torch.isnan(r.winner).all() and r.rounds == 0
    one = np.zeros((20, 20), bool)
    one[5, 5] = True
    assert torch.isnan(ransac_vote(one, np.ones((1, 2, 20, 20), np.float32)).winner).all()
    # All vectors parallel: no intersection is defined; the answer stays finite or NaN, never inf.
    mask = blob(40, 40, 20, 20, 10, 10)
    field = np.zeros((1, 2, 40, 40), np.float32)
    field[0, 0] = 1.0
    w = ransac_vote(mask, field).winner
    assert not torch.isinf(w).any()


def test_instances_are_split_by_their_centres():
    rng = np.random.default_rng(2)
    a, b = blob(cx=90, cy=120, rx=30, ry=30), blob(cx=220, cy=120, rx=35, ry=30)
    H, W = a.shape
    yy, xx = np.mgrid[0:H, 0:W]
    field = np.zeros((2, H, W), np.float32)
    for m, (u, v) in ((a, (95.0, 118.0)), (b, (215.0, 125.0))):
        ang = np.arctan2(v - yy, u - xx) + rng.normal(0, 0.01, (H, W))
        field[0][m], field[1][m] = np.cos(ang)[m], np.sin(ang)[m]
    masks = instance_masks(a | b, torch.from_numpy(field))
    assert len(masks) == 2
    got = sorted(masks, key=lambda m: int(torch.nonzero(m)[:, 1].float().mean()))
    for m, truth in zip(got, (a, b)):
        inter = (m.numpy() & truth).sum()
        assert inter / (m.numpy() | truth).sum() > 0.95


def test_paper_distribution_is_the_vote_weighted_mean_of_all_hypotheses():
    mask = blob()
    field = synthetic_field(np.array([[170.0, 110.0]]), mask, 0.01, 0.0, np.random.default_rng(4))
    r = ransac_vote(mask, field, seed=2, distribution="paper")
    # With no outliers every hypothesis is near the keypoint: the weighted mean is too.
    assert np.linalg.norm(r.mean.numpy()[0] - [170.0, 110.0]) < 1.0
    assert np.all(np.linalg.eigvalsh(r.cov.numpy()[0]) >= -1e-6)
