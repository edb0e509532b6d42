"""The evaluator end to end: an oracle network (perfect segmentation and vectors
from the ground truth) must give exact poses through voting and both PnPs; the
commands write their tables, curves and pictures."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the evaluator needs torch (the train extra)")

from pvnet_data import metrics, open_dataset  # noqa: E402
from pvnet_data.pvnet.data import PVNetData, class_table  # noqa: E402
from pvnet_data.pvnet.model import normalize  # noqa: E402
from pvnet_data.pvnet.predict import predict_poses  # noqa: E402
from pvnet_data.pvnet.targets import vector_targets  # noqa: E402

from conftest import REPO  # noqa: E402


class Oracle(torch.nn.Module):
    """Returns the ground truth of one sample as PVNet's outputs."""

    def __init__(self, sample, classes):
        super().__init__()
        H, W = sample["mask"].shape
        C, K = classes.num_classes, classes.num_keypoints
        self.seg = torch.zeros(1, C + 1, H, W)
        self.vertex = torch.zeros(1, C, K, 2, H, W)
        labels = np.zeros((H, W), np.int64)
        for i, inst in enumerate(sample["instances"]):
            c = classes.index(inst["obj_id"])
            m = sample["mask"] == i + 1
            labels[m] = c + 1
            v = vector_targets((sample["mask"] == i + 1).astype(np.uint16), [inst["keypoints_2d"]])
            self.vertex[0, c] += torch.from_numpy(v)
        self.seg.scatter_(1, torch.from_numpy(labels)[None, None], 10.0)

    def forward(self, image):
        return self.seg, self.vertex


class BatchOracle(torch.nn.Module):
    """:class:`Oracle` for a batch: each input image gets the outputs of the
    sample whose image it is; counts its forward passes."""

    def __init__(self, samples, classes):
        super().__init__()
        self.known = [(normalize(torch.from_numpy(s["rgb"])[None]), Oracle(s, classes)) for s in samples]
        self.calls = 0

    def forward(self, image):
        self.calls += 1
        outs = [next(o for x, o in self.known if torch.equal(x[0], row)) for row in image]
        return torch.cat([o.seg for o in outs]), torch.cat([o.vertex for o in outs])


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    import yaml

    from pvnet_data import render_dataset
    from pvnet_data.spec import load_spec
    from pvnet_data.renderers import RendererFactory

    from conftest import tiny_spec_dict

    tmp = tmp_path_factory.mktemp("eval")
    d = tiny_spec_dict(tmp / "data")
    d["camera"] = {"width": 320, "height": 240, "K": [[286.2, 0, 160.6], [0, 286.8, 121.0], [0, 0, 1]]}
    d["renders"] = {"count": 4, "viewpoints": {"distance_m": [0.3, 0.4]}}
    d["composites"] = {"count": 2, "instances": [2, 2], "min_visib_fract": 0.6, "viewpoints": {"distance_m": [0.3, 0.4]}}
    (tmp / "s.yaml").write_text(yaml.safe_dump(d))
    return render_dataset(load_spec(tmp / "s.yaml"), RendererFactory("osmesa", 1), workers=1, progress=False), tmp


@pytest.mark.parametrize("pnp", ["uncertainty", "epnp"])
def test_oracle_outputs_give_exact_poses(data, pnp):
    root, _ = data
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


def run(*args):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, str(REPO / "cli.py"), *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=900)


def test_poses_of_a_batch_equal_those_of_each_image(data):
    """Pose validation's batched path: one forward pass for several images, then
    each image's voting and PnP, gives each image's own poses."""
    from pvnet_data.pvnet.hooks import pose_validation
    from pvnet_data.pvnet.predict import predict_poses_batch

    root, _ = data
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


def test_train_evaluate_predict_commands(data):
    root, tmp = data
    r = run("train", "--data", root / "renders", "--val", root / "composites", "--out", tmp / "run", "--epochs", "1",
            "--batch-size", "2", "--steps-per-epoch", "2", "--input-size", "64x64", "--workers", "0", "--quiet")
    assert r.returncode == 0, r.stderr
    r = run("evaluate", "--model", tmp / "run", "--data", root / "composites", "--out", tmp / "ev", "--quiet")
    assert r.returncode == 0, r.stderr
    assert "ADD(-S) 10%" in r.stdout and "mean" in r.stdout
    res = json.loads((tmp / "ev" / "results.json").read_text())
    assert res["objects"][0]["instances"] == 4 and set(res["mean"]) >= {"add_s_10", "proj_5px", "add_s_auc"}
    assert (tmp / "ev" / "results.csv").read_text().count("\n") == 3
    assert (tmp / "ev" / "curves.png").is_file() and (tmp / "ev" / "result_000.png").is_file()
    import cv2

    s = open_dataset(root / "renders")[0]
    cv2.imwrite(str(tmp / "img.png"), s["rgb"][..., ::-1])
    K = s["K"]
    r = run("predict", "--model", tmp / "run", tmp / "img.png", "--K", f"{K[0,0]},{K[1,1]},{K[0,2]},{K[1,2]}",
            "--out", tmp / "pred")
    assert r.returncode == 0, r.stderr
    poses = json.loads((tmp / "pred" / "poses.json").read_text())
    assert poses[0]["image"].endswith("img.png") and "instances" in poses[0]
    r = run("predict", "--model", tmp / "run", tmp / "missing.png", "--K", "1,1,1,1", "--out", tmp / "pred")
    assert r.returncode == 2 and "missing.png: cannot read this image" in r.stderr
    r = run("train", "--resume", tmp / "nothing")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_the_bar_counts_images_evaluated_not_images_read(data, tmp_path, monkeypatch, capfd):
    """The bar of evaluate reaches N/N when the last image's poses are found (it
    reached it before the batch's forward pass, voting and PnP had run: 1/1,
    then tens of seconds of silence); then a line says what is left."""
    from pvnet_data.pvnet import evaluate as ev
    from pvnet_data.pvnet import predict

    root, _ = data
    ds = open_dataset(root / "renders")
    classes = class_table([ds])
    oracle = BatchOracle([ds[j] for j in range(len(ds))], classes)
    monkeypatch.setattr(ev, "load_model", lambda run, device: (oracle, classes))
    posed, counted = [], []
    real = predict.poses_from_outputs
    monkeypatch.setattr(predict, "poses_from_outputs", lambda *a, **k: posed.append(1) or real(*a, **k))

    def bar(iterable, **options):
        for item in iterable:
            counted.append(len(posed))  # images with their poses found when the bar counts one more
            yield item

    monkeypatch.setattr(ev, "progress_bar", bar)
    result = ev.evaluate(tmp_path / "run", [root / "renders"], tmp_path / "ev", progress=True, batch_size=8)
    assert oracle.calls == 1 and counted == [1, 2, 3, 4]
    assert result["objects"][0]["add_s_10"] == 1.0 and result["objects"][0]["no_pose"] == 0
    assert "evaluate: 4 instances; writing results.json, results.csv and curves.png" in capfd.readouterr().err


def test_a_missed_or_failed_pose_counts_as_wrong_and_the_mean_stays_finite():
    """An instance without a pose (none found, or PnP's fit ran off: see
    test_pnp_metrics) is wrong in every accuracy and counted in no_pose; the
    mean and median ADD are over the posed instances, never inf or 4e33."""
    from pvnet_data.pvnet.evaluate import _add_to_rows, format_table, object_table
    from pvnet_data.pvnet.predict import InstanceError

    info = {"name": "torus", "diameter": 0.11, "symmetric": False}
    pose = {"R": np.eye(3), "t": np.zeros(3)}
    rows = {}
    for e in (InstanceError(2, {}, pose, 0.005, 1.0, 0.004, 2.0), InstanceError(2, {}, pose, 0.007, 2.0, 0.006, 3.0),
              InstanceError(2, {}, None, np.nan, np.nan, np.nan, np.nan),
              InstanceError(2, {}, pose, np.inf, np.inf, np.inf, 90.0)):
        _add_to_rows(rows, e, info)
    table, mean = object_table(rows)
    row = table[0]
    assert row["instances"] == 4 and row["no_pose"] == 2 and mean["no_pose"] == 2
    assert row["add_s_10"] == 0.5 and row["proj_5px"] == 0.5 and row["cm5_deg5"] == 0.5
    assert row["mean_add_mm"] == pytest.approx(6.0) and row["median_add_mm"] == pytest.approx(6.0)
    text = format_table({"objects": table, "mean": mean, "pnp": "uncertainty"})
    assert text.splitlines()[0].endswith("no pose") and text.splitlines()[1].endswith(" 2")
