"""Training targets (pvnet_data.pvnet.targets): unit vectors from each object
pixel towards each keypoint, checked against the geometry (parallel to the
offset, pointing at it), class labels, and the batched torch field equal to
the per-sample numpy reference."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the targets are made in torch (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data.pvnet.targets import batch_targets, class_labels, vector_field, vector_targets  # noqa: E402


def test_vectors_point_at_the_keypoints():
    mask = np.zeros((40, 50), np.uint16)
    mask[10:20, 5:15] = 1
    mask[25:35, 30:45] = 2
    kps = [np.array([[12.3, 14.8], [-30.0, 70.0], [49.5, 0.2]]), np.array([[100.0, -20.0], [36.4, 30.7], [0, 0]])]
    v = vector_targets(mask, kps)
    assert v.shape == (3, 2, 40, 50)
    for inst, kp in enumerate(kps):
        ys, xs = np.nonzero(mask == inst + 1)
        for k, (u, w) in enumerate(kp):
            d = np.stack([u - xs, w - ys], 1)
            vec = v[k, :, ys, xs]  # (P, 2): advanced indices come first
            np.testing.assert_allclose(np.linalg.norm(vec, axis=1), 1.0, atol=1e-6)
            np.testing.assert_allclose(d[:, 0] * vec[:, 1] - d[:, 1] * vec[:, 0], 0.0, atol=1e-4)  # parallel
            assert np.all((d * vec).sum(1) > 0)  # and towards it
    assert np.all(v[:, :, mask == 0] == 0)
    np.testing.assert_array_equal(class_labels(mask, [4, 1])[mask == 1], 5)


def test_batched_vector_field_equals_the_per_sample_targets():
    """The trainer's targets, made per batch in torch (several instances, padded
    keypoint rows, keypoints far outside the crop), equal the numpy reference."""

    rng = np.random.default_rng(4)
    masks, rows, want = [], [], []
    for n_inst in (2, 1, 0):
        mask = np.zeros((40, 56), np.uint16)
        if n_inst >= 1:
            mask[5:30, 8:40] = 1
            mask[rng.random(mask.shape) < 0.3] = 0
        if n_inst >= 2:
            mask[28:39, 30:55] = 2
        kps = [np.concatenate([rng.uniform(-800, 800, (4, 2)), rng.uniform(0, 56, (5, 2))]) for _ in range(n_inst)]
        want.append(vector_targets(mask, kps) if kps else np.zeros((9, 2, 40, 56), np.float32))
        table = np.full((3, 9, 2), np.nan)
        if kps:
            table[:n_inst] = kps
        masks.append(mask)
        rows.append(table)
    got = vector_field(torch.from_numpy(np.stack(masks).astype(np.uint8)), torch.from_numpy(np.stack(rows)))
    assert got.dtype == torch.float32 and got.shape == (3, 9, 2, 40, 56)
    np.testing.assert_allclose(got.numpy(), np.stack(want), atol=3e-7, rtol=0)


def test_class_labels_are_one_plus_each_instances_class():
    mask = np.array([[0, 1, 2], [2, 0, 3]], np.uint16)
    np.testing.assert_array_equal(class_labels(mask, [4, 0, 2]), [[0, 5, 1], [1, 0, 3]])
    assert class_labels(mask, [4, 0, 2]).dtype == np.int64


def test_batch_targets_are_the_masks_labels_and_field_of_a_batch():
    mask = torch.zeros(1, 4, 5, dtype=torch.uint8)
    mask[0, 1:3, 1:4] = 1
    kps = torch.tensor([[[[0.0, 0.0], [4.0, 3.0]]]], dtype=torch.float64)  # (B, I, K+1, 2)
    out = batch_targets({"mask": mask, "label": mask.clone(), "instance_keypoints": kps}, "cpu")
    assert out["mask"].dtype == out["label"].dtype == torch.int64
    torch.testing.assert_close(out["vertex"], vector_field(mask, kps))
    np.testing.assert_allclose(out["vertex"][0].numpy(), vector_targets(mask[0].numpy(), [kps[0, 0].numpy()]),
                               atol=3e-7)
