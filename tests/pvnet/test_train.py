"""Training runs (pvnet_data.pvnet.train): a resumed run continues from the
same state, what a resume may change, two processes under torchrun, and what
a run folder holds."""

from __future__ import annotations

import json

import pytest

torch = pytest.importorskip("torch", reason="training needs torch (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data.errors import PvnetDataError  # noqa: E402
from pvnet_data.pvnet.checkpoint import load_model  # noqa: E402
from pvnet_data.pvnet.model import PVNet  # noqa: E402
from pvnet_data.pvnet.train import resume, train  # noqa: E402
from pvnet_data.spec import TrainSpec  # noqa: E402


def test_resumed_run_continues_from_the_same_state(tiny_data, tmp_path):
    spec = TrainSpec(epochs=2, batch_size=2, input_size=(64, 64), steps_per_epoch=2, workers=0, val_fraction=0.2,
                     val_samples=2, log_every=1)
    straight = train(spec, [tiny_data], [], tmp_path / "straight", progress=False)
    first = train(spec.model_copy(update={"epochs": 1}), [tiny_data], [], tmp_path / "resumed", progress=False)
    train(spec, [tiny_data], [], first, resume=True, progress=False)
    a = torch.load(straight / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=True)
    assert a["epoch"] == b["epoch"] == 1 and a["step"] == b["step"]
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=1e-5, atol=1e-6)
    rows = [json.loads(x) for x in (straight / "metrics.jsonl").read_text().splitlines()]
    train_rows = [r for r in rows if r["kind"] == "train"]
    assert {"epoch", "step", "loss", "loss_vote", "loss_seg", "img_per_s", "data_wait_pct"} <= set(train_rows[0])
    assert all(r["img_per_s"] > 0 and 0 <= r["data_wait_pct"] <= 100 for r in train_rows)
    assert any(r["kind"] == "val" and "val_kp_err_px" in r and "val_iou" in r for r in rows)
    assert (straight / "loss.png").stat().st_size > 1000
    settings = json.loads((straight / "settings.json").read_text())
    assert settings["num_val"] >= 1 and settings["num_train"] + settings["num_val"] == 12  # held out, not shared
    env = json.loads((straight / "environment.json").read_text())
    assert env["torch"] == torch.__version__

    with pytest.raises(PvnetDataError, match="holds a run already"):
        train(spec, [tiny_data], [], straight, progress=False)
    with pytest.raises(PvnetDataError, match="other settings"):
        train(spec.model_copy(update={"lr": 0.5}), [tiny_data], [], straight, resume=True, progress=False)

    # A checkpoint loads into a fresh model and gives the same outputs.
    model, classes = load_model(straight)
    fresh = PVNet(classes.num_classes, classes.num_keypoints)
    fresh.load_state_dict(a["model"])
    fresh.eval()
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        for u, v in zip(model(x), fresh(x)):
            torch.testing.assert_close(u, v)


def test_distributed_training_under_torchrun(tiny_data, tmp_path):
    """Two processes on the CPU (gloo): one run folder, written by rank 0."""
    import os
    import subprocess
    import sys

    from conftest import REPO

    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", str(REPO / "cli.py"),
                        "train", "--data", str(tiny_data), "--out", str(tmp_path / "ddp"), "--epochs", "1",
                        "--batch-size", "2", "--steps-per-epoch", "2", "--input-size", "64x64", "--workers", "0",
                        "--quiet"], capture_output=True, text=True, timeout=600,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.count("wrote") == 1
    ckpt = torch.load(tmp_path / "ddp" / "checkpoint.pt", weights_only=True)
    assert ckpt["epoch"] == 0 and ckpt["step"] == 2


def test_resume_changes_only_epochs_and_workers(tiny_data, tmp_path):
    spec = TrainSpec(epochs=1, batch_size=2, input_size=(64, 64), steps_per_epoch=1, workers=0, val_samples=1,
                     val_pose_samples=0, log_every=1)
    run = train(spec, [tiny_data], [], tmp_path / "run", progress=False)
    for given in ({"batch_size": 4}, {"steps_per_epoch": 3, "epochs": 2}, {"input_size": [32, 32]},
                  {"backbone_weights": "r.pth"}, {"set": ["lr=0.1"]}, {"data": [str(tiny_data)]},
                  {"val": [str(tiny_data)]}, {"spec": "s.yaml"}):
        with pytest.raises(PvnetDataError, match="only epochs and workers can change") as err:
            resume(run, given, progress=False)
        for name in given:
            if name != "epochs":
                assert name in str(err.value)
    before = json.loads((run / "settings.json").read_text())
    assert before["train"]["epochs"] == 1
    resume(run, {"epochs": 2, "workers": 1, "batch_size": None, "set": []}, progress=False)
    after = json.loads((run / "settings.json").read_text())
    assert after["train"]["epochs"] == 2 and after["train"]["workers"] == 1
    assert load_model(run)[0] is not None
    assert torch.load(run / "checkpoint.pt", weights_only=True)["epoch"] == 1


def test_a_cpu_run_trains_the_plain_float32_path():
    # On a CPU, bfloat16 autocast and channels-last convolutions are slower than the
    # plain path (benchmarks/train_throughput.py --against): a run takes them only on
    # CUDA, whatever train.amp says, and its step autocasts nothing.
    import numpy as np

    from pvnet_data.pvnet.data import ClassTable
    from pvnet_data.pvnet.train import Dist, Trainer, _build_model

    classes = ClassTable((1,), (np.zeros((9, 3)),), (0.1,), ("obj",))
    cpu = torch.device("cpu")
    model, optimizer, scheduler, scaler, amp_dtype = _build_model(TrainSpec(amp=True), classes, cpu)
    assert amp_dtype is None and not scaler.is_enabled()
    conv = model.backbone.conv1.weight
    assert conv.dtype == torch.float32 and conv.is_contiguous()
    assert not conv.is_contiguous(memory_format=torch.channels_last)
    trainer = Trainer(model, optimizer, scheduler, scaler, None, TrainSpec(), cpu, Dist(), [], amp_dtype=amp_dtype,
                      progress=False)
    assert trainer.channels_last is False
    seen = []
    model.register_forward_hook(lambda m, i, o: seen.append((torch.is_autocast_enabled("cpu"), o[0].dtype)))
    batch = {"image": torch.zeros(1, 32, 32, 3, dtype=torch.uint8), "mask": torch.zeros(1, 32, 32, dtype=torch.uint8),
             "label": torch.zeros(1, 32, 32, dtype=torch.uint8),
             "instance_keypoints": torch.full((1, 1, 9, 2), float("nan"), dtype=torch.float64),
             "keypoints": torch.full((1, 9, 2), float("nan")), "class": torch.tensor([-1])}
    trainer.run_step(batch)
    assert seen == [(False, torch.float32)]
