"""Training data (pvnet_data.pvnet.data), on made-up data sets where no image
is needed: the class table of several data sets (sorted ids, keypoints that
must agree), its JSON round trip, held-out items disjoint from the rest, and
a symmetric object's keypoints from its canonical pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the training data are torch's (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data.errors import DatasetError  # noqa: E402
from pvnet_data.geometry import project_points, rotation_about_axis  # noqa: E402
from pvnet_data.pvnet.data import ClassTable, PVNetData, class_table, split_items  # noqa: E402

KP = np.array([[0.05, 0.0, 0.0], [0.0, 0.03, 0.01], [0.0, 0.0, 0.0]])
K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


class FakeDataset:
    """What the training data read of a data set without its samples: its objects, its length."""

    def __init__(self, objects: dict, n: int = 0, root: str = "fake"):
        self.objects, self.n, self.root = objects, n, root

    def __len__(self):
        return self.n


def _obj(name, kp=KP, **extra):
    return {"name": name, "keypoints_3d": kp, "diameter": 0.1, **extra}


def test_the_class_table_is_every_object_sorted_by_id():
    table = class_table([FakeDataset({7: _obj("can")}), FakeDataset({2: _obj("duck"), 7: _obj("can")})])
    assert table.obj_ids == (2, 7) and table.names == ("duck", "can") and table.index(7) == 1
    assert (table.num_classes, table.num_keypoints) == (2, 3)
    assert table.digests == (None, None)  # no model files
    back = ClassTable.from_json(table.to_json())
    assert back.obj_ids == table.obj_ids and all(np.array_equal(a, b) for a, b in zip(back.keypoints_3d,
                                                                                      table.keypoints_3d))


@pytest.mark.parametrize("datasets, words", [
    ([FakeDataset({1: _obj("a")}), FakeDataset({1: _obj("a", KP + 1e-3)})], "object 1 has other keypoints"),
    ([FakeDataset({1: _obj("a"), 2: _obj("b", KP[:2])})], "objects have different keypoint counts [2, 3]"),
    ([FakeDataset({})], "no objects in the training data"),
])
def test_a_class_table_that_cannot_be_is_named(datasets, words):
    with pytest.raises(DatasetError, match=words.replace("[", r"\[").replace("]", r"\]")):
        class_table(datasets)


def test_a_table_with_digests_for_other_objects_is_refused():
    d = class_table([FakeDataset({1: _obj("a")})]).to_json()
    d["mesh_digests"] = ["x", "y"]
    with pytest.raises(ValueError, match="2 mesh digests for 1 objects"):
        ClassTable.from_json(d)


@pytest.mark.parametrize("fraction, held", [(0.0, 0), (0.2, 3), (0.5, 8), (0.01, 1)])
def test_held_out_items_are_disjoint_from_the_rest_and_drawn_by_the_seed(fraction, held):
    datasets = [FakeDataset({}, 10), FakeDataset({}, 6)]
    train, val = split_items(datasets, fraction, seed=3)
    everything = [(0, j) for j in range(10)] + [(1, j) for j in range(6)]
    assert len(val) == held and sorted(train + val) == everything and not set(train) & set(val)
    assert split_items(datasets, fraction, seed=3) == (train, val)
    if held >= 3:
        assert split_items(datasets, fraction, seed=4)[1] != val


def test_a_symmetric_objects_keypoints_come_from_its_canonical_pose():
    """A half turn about z is a symmetry: a pose and the pose turned by it give the
    same keypoints, those of the equivalent pose least turned from the camera."""
    half = np.diag([-1.0, -1.0, 1.0, 1.0]).ravel().tolist()
    ds = FakeDataset({1: _obj("sym", symmetries_discrete=[half]), 2: _obj("plain")})
    data = PVNetData([ds], [], class_table([ds]), (64, 64))
    R = rotation_about_axis([0.2, 1.0, 0.1], 2.8)  # turned more than a right angle
    t = np.array([0.01, 0.0, 0.6])
    turned = R @ rotation_about_axis([0, 0, 1], math.pi)
    a = data.keypoints({"obj_id": 1, "R": R, "t": t, "K": K, "keypoints_2d": None})
    b = data.keypoints({"obj_id": 1, "R": turned, "t": t, "K": K, "keypoints_2d": None})
    np.testing.assert_allclose(a, b, atol=1e-9)
    least = min((R, turned), key=lambda Q: np.arccos(np.clip((np.trace(Q) - 1) / 2, -1, 1)))
    np.testing.assert_allclose(a, project_points(KP, K, least, t), atol=1e-9)
    plain = project_points(KP, K, R, t)
    np.testing.assert_array_equal(data.keypoints({"obj_id": 2, "R": R, "t": t, "K": K, "keypoints_2d": plain}), plain)
