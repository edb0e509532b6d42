"""The trainer's hooks (pvnet_data.pvnet.hooks): the metrics log's rows, at
step 1 and every ``log_every`` steps, with throughput and data wait worked out
by hand from a made-up trainer's step times; the validation line's words."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

torch = pytest.importorskip("torch", reason="the hooks are the trainer's (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data.pvnet.hooks import Hook, MetricsLog, validation_line  # noqa: E402


def test_the_metrics_log_writes_a_row_at_step_one_and_every_log_every_steps(tmp_path):
    log = MetricsLog(tmp_path / "metrics.jsonl", log_every=3)
    trainer = SimpleNamespace(epoch=0, step=0, world=2, batch_images=4, data_wait=0.0, step_time=0.0,
                              last={"loss": 1.0}, optimizer=SimpleNamespace(param_groups=[{"lr": 0.01}]))
    log.before_train(trainer)
    log.before_epoch(trainer)
    for step, (wait, busy) in enumerate([(0.1, 0.5), (0.0, 0.25), (0.05, 0.25), (0.2, 0.5)], start=1):
        trainer.step, trainer.data_wait, trainer.step_time = step, wait, busy
        trainer.last = {"loss": 1.0 / step}
        log.after_step(trainer)
    log.write({"kind": "val", "epoch": 0, "step": 4})
    log.after_train(trainer)
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [(r["kind"], r["step"]) for r in rows] == [("train", 1), ("train", 3), ("val", 4)]
    first, third = rows[0], rows[1]
    # Step 1 alone: 4 images on each of 2 processes in 0.5 s, 0.1 s of it waiting.
    assert first["img_per_s"] == pytest.approx(16.0) and first["data_wait_pct"] == pytest.approx(20.0)
    # Steps 2 and 3 since: 8 images a process in 0.5 s, 0.05 s waiting.
    assert third["img_per_s"] == pytest.approx(32.0) and third["data_wait_pct"] == pytest.approx(10.0)
    assert third["loss"] == pytest.approx(1 / 3) and third["lr"] == 0.01 and third["step_s"] == 0.25
    assert log.file is None  # closed


def test_a_hook_does_nothing_unless_told():
    h = Hook()
    for call in (h.before_train, h.before_epoch, h.after_step, h.after_epoch, h.after_train):
        assert call(None) is None


def test_the_validation_line_says_the_numbers():
    result = {"val_iou": 0.8123, "val_kp_err_px": 3.456, "val_kp_err_median_px": 2.0, "val_samples": 20}
    assert validation_line(4, result) == ("epoch 5: validation IoU 0.812, keypoint error 3.46 px (median 2.00) "
                                          "on 20 held-out samples")
    poses = {**result, "val_add_s_10": 0.75, "val_proj_5px": 0.5, "val_pose_instances": 8}
    assert validation_line(0, poses).endswith("samples; ADD(-S) 75.0 %, 2D projection 50.0 % on 8 instances")
