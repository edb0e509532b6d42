"""Poses from PVNet's outputs (pvnet_data.pvnet.predict): an oracle network
(perfect segmentation and vectors from the ground truth) gives the annotated
poses through voting and both PnPs, two instances of one class told apart;
a batch's poses are each image's own, and pose validation counts them."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="predicting needs torch (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data import metrics, open_dataset  # noqa: E402
from pvnet_data.pvnet.data import PVNetData, class_table  # noqa: E402
from pvnet_data.pvnet.predict import predict_poses  # noqa: E402

from pvnet.oracle import BatchOracle, Oracle  # noqa: E402


@pytest.mark.parametrize("pnp", ["uncertainty", "epnp"])
def test_oracle_outputs_give_exact_poses(pose_data, pnp):
    root, _ = pose_data
    ds = open_dataset(root)
    classes = class_table([ds])
    from pvnet_data.assets.models import load_mesh

    pts = np.asarray(load_mesh(ds.objects[1]["model_path"], "m").vertices)
    checked = 0
    for s in ds:
        poses = predict_poses(Oracle(s, classes), classes, s["rgb"], s["K"], pnp=pnp, min_pixels=30)
        assert len(poses) == len(s["instances"])  # two instances of one class are told apart
        for inst in s["instances"]:
            best = min(metrics.add(p["R"], p["t"], inst["R"], inst["t"], pts) for p in poses)
            assert best < 0.02 * ds.objects[1]["diameter"], (s["id"], best)
            checked += 1
    assert checked == 8


def test_poses_of_a_batch_equal_those_of_each_image(pose_data):
    """Pose validation's batched path: one forward pass for several images, then
    each image's voting and PnP, gives each image's own poses."""
    from pvnet_data.pvnet.hooks import pose_validation
    from pvnet_data.pvnet.predict import predict_poses_batch

    root, _ = pose_data
    ds = open_dataset(root)
    classes = class_table([ds])
    samples = [ds[j] for j in range(len(ds))]
    oracle = BatchOracle(samples, classes)
    batch = predict_poses_batch(oracle, classes, [s["rgb"] for s in samples], [s["K"] for s in samples],
                                seeds=list(range(len(samples))), min_pixels=30)
    assert oracle.calls == 1
    for n, (s, got) in enumerate(zip(samples, batch)):
        want = predict_poses(Oracle(s, classes), classes, s["rgb"], s["K"], seed=n, min_pixels=30)
        assert len(got) == len(want) == len(s["instances"])
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a["R"], b["R"])
            np.testing.assert_array_equal(a["t"], b["t"])
    val = PVNetData([ds], [(0, j) for j in range(len(ds))], classes, (64, 64), None)
    oracle.calls = 0
    result = pose_validation(oracle, classes, val, "cpu", len(ds), batch_size=4)
    assert oracle.calls == 2 and result["val_pose_instances"] == 8 and result["val_add_s_10"] == 1.0
