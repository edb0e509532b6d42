"""The evaluator (pvnet_data.pvnet.evaluate) end to end: the commands write
their tables, curves and pictures; the bar counts images evaluated; a missed
pose counts as wrong. (Poses from an oracle network: test_predict.py.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the evaluator needs torch (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data import open_dataset  # noqa: E402
from pvnet_data.pvnet.data import class_table  # noqa: E402

from pvnet.oracle import BatchOracle  # noqa: E402

from conftest import REPO  # noqa: E402


def run(*args):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, str(REPO / "cli.py"), *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=900)


def test_train_evaluate_predict_commands(pose_data):
    root, tmp = pose_data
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


def test_the_bar_counts_images_evaluated_not_images_read(pose_data, tmp_path, monkeypatch, capfd):
    """The bar of evaluate reaches N/N when the last image's poses are found (it
    reached it before the batch's forward pass, voting and PnP had run: 1/1,
    then tens of seconds of silence); then a line says what is left."""
    from pvnet_data.pvnet import evaluate as ev
    from pvnet_data.pvnet import predict

    root, _ = pose_data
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
    tests/pvnet/test_pnp.py) is wrong in every accuracy and counted in no_pose; the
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
