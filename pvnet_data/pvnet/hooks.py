"""The training loop's hooks, after detectron2's engine: each one does one thing
around :class:`pvnet_data.pvnet.trainer.Trainer`'s loop, which calls

* ``before_train()`` once, before the first epoch;
* ``before_epoch()`` at the start of each epoch, once its loader is made;
* ``after_step()`` after each optimizer step;
* ``after_epoch()`` after each epoch (its scheduler step and, under DDP, the
  barrier);
* ``after_train()`` once at the end, also when training fails (clean-up).

A hook reads the trainer's state: ``model`` (unwrapped), ``optimizer``,
``scheduler``, ``scaler``, ``device``, ``epoch`` (0-based), ``epochs``,
``step`` (optimizer steps so far), ``world`` (processes), ``last`` (the last
step's ``loss``, ``loss_vote``, ``loss_seg`` as floats), ``batch_images``
(images in the last step's batch, on this process), ``data_wait`` and
``step_time`` (the last step's seconds waiting for its batch, and in all).

Rank 0 alone gets the hooks that write the run folder.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from pvnet_data import metrics as pose_metrics
from pvnet_data.pvnet import checkpoint
from pvnet_data.pvnet.data import ClassTable, PVNetData
from pvnet_data.pvnet.loader import make_loader, shutdown_loader
from pvnet_data.pvnet.model import normalize
from pvnet_data.pvnet.predict import instance_errors, predict_in_batches
from pvnet_data.pvnet.voting import ransac_vote

__all__ = ["Hook", "CheckpointHook", "MetricsLog", "ValidationHook", "PlotHook", "validate", "pose_validation",
           "validation_line", "plot_metrics"]


class Hook:
    """A hook that does nothing; subclasses override the calls they need."""

    def before_train(self, trainer) -> None:
        pass

    def before_epoch(self, trainer) -> None:
        pass

    def after_step(self, trainer) -> None:
        pass

    def after_epoch(self, trainer) -> None:
        pass

    def after_train(self, trainer) -> None:
        pass


class CheckpointHook(Hook):
    """RUN/checkpoint.pt and RUN/model.pt after every epoch."""

    def __init__(self, run: Path, settings: dict, classes: ClassTable, input_size):
        self.run, self.settings, self.classes, self.input_size = Path(run), settings, classes, input_size

    def after_epoch(self, trainer) -> None:
        checkpoint.save_checkpoint(self.run, trainer.model, trainer.optimizer, trainer.scheduler, trainer.scaler,
                                   trainer.epoch, trainer.step, self.settings)
        checkpoint.save_model(self.run, trainer.model, self.classes, trainer.epoch, self.input_size)


class MetricsLog(Hook):
    """RUN/metrics.jsonl, appended to: a ``train`` row at step 1 and every
    ``log_every`` steps (losses, learning rate, images per second over all
    processes since the last row; ``data_wait_pct``: the share of the steps' time
    since the last row spent waiting for batches, ``step_s``: the last step's
    seconds); other hooks add rows with :meth:`write`."""

    def __init__(self, path: Path, log_every: int):
        self.path, self.log_every = Path(path), log_every
        self.file = None
        self._t_last, self._seen, self._wait, self._busy = time.perf_counter(), 0, 0.0, 0.0

    def before_train(self, trainer) -> None:
        self.file = open(self.path, "a")

    def before_epoch(self, trainer) -> None:
        self._seen, self._wait, self._busy = 0, 0.0, 0.0

    def after_step(self, trainer) -> None:
        self._seen += trainer.batch_images
        self._wait += trainer.data_wait
        self._busy += trainer.step_time
        if trainer.step % self.log_every == 0 or trainer.step == 1:
            self.write({"kind": "train", "epoch": trainer.epoch, "step": trainer.step, **trainer.last,
                        "lr": trainer.optimizer.param_groups[0]["lr"],
                        "img_per_s": self._seen * trainer.world / max(self._busy, 1e-9),
                        "data_wait_pct": 100.0 * self._wait / max(self._busy, 1e-9),
                        "step_s": trainer.step_time})
            self._seen, self._wait, self._busy = 0, 0.0, 0.0

    def write(self, row: dict) -> None:
        """Append one JSON row and flush it."""
        self.file.write(json.dumps(row) + "\n")
        self.file.flush()

    def after_train(self, trainer) -> None:
        if self.file is not None:
            self.file.close()
            self.file = None


class ValidationHook(Hook):
    """Every ``val_every`` epochs and after the last: :func:`validate` and, with
    ``pose_samples``, :func:`pose_validation`; a ``val`` row in the metrics log
    and, with ``progress``, one line on stderr."""

    def __init__(self, val_data: PVNetData, classes: ClassTable, train_spec, log: MetricsLog, progress: bool):
        self.val_data, self.classes, self.spec, self.log, self.progress = val_data, classes, train_spec, log, progress
        self.loader = None  # made once: its workers persist across validations

    def after_epoch(self, trainer) -> None:
        epoch, spec = trainer.epoch, self.spec
        if (epoch + 1) % spec.val_every != 0 and epoch + 1 != trainer.epochs:
            return
        if self.loader is None:
            n, bs = min(len(self.val_data), spec.val_samples), spec.batch_size
            self.loader = make_loader(self.val_data, bs, spec.workers, pin_memory=trainer.device.type == "cuda",
                                      batches=[list(range(k, min(k + bs, n))) for k in range(0, n, bs)])
        result = validate(trainer.model, self.loader, self.classes, trainer.device, spec.val_samples,
                          getattr(trainer, "amp_dtype", None))
        if spec.val_pose_samples:
            result.update(pose_validation(trainer.model, self.classes, self.val_data, trainer.device,
                                          spec.val_pose_samples))
        self.log.write({"kind": "val", "epoch": epoch, "step": trainer.step, **result})
        if self.progress:
            print(validation_line(epoch, result), file=sys.stderr)

    def after_train(self, trainer) -> None:
        shutdown_loader(self.loader)  # persistent workers would wait for the next validation
        self.loader = None


class PlotHook(Hook):
    """RUN/loss.png redrawn from RUN/metrics.jsonl after every epoch."""

    def __init__(self, run: Path):
        self.run = Path(run)

    def after_epoch(self, trainer) -> None:
        plot_metrics(self.run)


def validation_line(epoch: int, result: dict) -> str:
    """The line printed after a validation (``epoch`` 0-based)."""
    pose = (f"; ADD(-S) {100 * result['val_add_s_10']:.1f} %, 2D projection "
            f"{100 * result['val_proj_5px']:.1f} % on {result['val_pose_instances']} instances"
            if "val_add_s_10" in result else "")
    return (f"epoch {epoch + 1}: validation IoU {result['val_iou']:.3f}, keypoint error "
            f"{result['val_kp_err_px']:.2f} px (median {result['val_kp_err_median_px']:.2f}) "
            f"on {result['val_samples']} held-out samples{pose}")


@torch.no_grad()
def validate(model, loader, classes: ClassTable, device, max_samples: int, amp_dtype=None) -> dict:
    """Segmentation IoU per class (averaged) and keypoint error (pixels, from RANSAC
    voting over the predicted mask) of each crop's first instance, on batches of
    ``loader`` until ``max_samples`` crops are seen.

    Args:
        model: the PVNet (put back in training mode afterwards).
        loader: a DataLoader over validation :class:`PVNetData`.
        classes: the class table.
        device: where the model is.
        max_samples: stop after the batch that reaches this many crops.
        amp_dtype: autocast the forward pass to this dtype (None: off).

    Returns:
        ``val_iou``, ``val_kp_err_px``, ``val_kp_err_median_px``, ``val_found``
        (share of crops whose object was segmented) and ``val_samples``.
    """
    model.eval()
    device = torch.device(device)
    inter = np.zeros(classes.num_classes)
    union = np.zeros(classes.num_classes)
    errors, missed, seen = [], 0, 0
    for batch in loader:
        with torch.autocast(device.type, dtype=amp_dtype or torch.float16, enabled=amp_dtype is not None):
            seg, vertex = model(normalize(batch["image"].to(device, non_blocking=True)))
        pred = seg.argmax(1)  # stays on the device: IoU counts and voting there
        label = batch["label"].to(device, non_blocking=True).to(torch.int64)
        c = torch.arange(1, classes.num_classes + 1, device=device)[:, None, None, None]
        p, g = pred[None] == c, label[None] == c
        inter += (p & g).sum((1, 2, 3)).cpu().numpy()
        union += (p | g).sum((1, 2, 3)).cpu().numpy()
        for b in range(pred.shape[0]):
            c = int(batch["class"][b])
            if c < 0:
                continue
            seen += 1
            m = pred[b] == c + 1
            if m.sum() < 10:
                missed += 1
                continue
            field = vertex[b, c].float()
            field = field / field.norm(dim=1, keepdim=True).clamp_min(1e-9)
            r = ransac_vote(m.to(field.device), field, seed=seen)
            gt = batch["keypoints"][b].to(r.winner.device)
            errors.append(float((r.winner - gt).norm(dim=-1).mean()))
        if seen >= max_samples:
            break
    model.train()
    iou = inter / np.maximum(union, 1)
    return {"val_iou": float(iou[union > 0].mean()) if (union > 0).any() else 0.0,
            "val_kp_err_px": float(np.mean(errors)) if errors else float("nan"),
            "val_kp_err_median_px": float(np.median(errors)) if errors else float("nan"),
            "val_found": float(len(errors) / max(seen, 1)), "val_samples": seen}


@torch.no_grad()
def pose_validation(model, classes: ClassTable, val_data: PVNetData, device, max_samples: int,
                    batch_size: int = 8) -> dict:
    """ADD(-S) accuracy (10 % of the diameter) and 2D projection accuracy (5 px) on
    up to ``max_samples`` whole validation images (uncropped, so that K holds),
    ``batch_size`` images of one size to a forward pass, voting on the device.

    Args:
        model: the PVNet (put back in training mode afterwards).
        classes: the class table.
        val_data: the validation data; its whole images are used, not its crops.
        device: where the model is.
        max_samples: how many images.
        batch_size: images per forward pass.

    Returns:
        ``val_add_s_10``, ``val_proj_5px`` and ``val_pose_instances``.
    """
    model.eval()
    points, adds, projs = {}, [], []
    items = val_data.items[:max_samples]
    samples = ((n, val_data.datasets[d][j]) for n, (d, j) in enumerate(items))
    for n, s, found in predict_in_batches(model, classes, samples, device, batch_size=batch_size):
        ds = val_data.datasets[items[n][0]]
        known = [x for x in s["instances"] if x["obj_id"] in classes.obj_ids]
        for e in instance_errors(known, found, ds.objects, points):
            adds.append(e.add / ds.objects[e.obj_id]["diameter"] if e.found else np.inf)
            projs.append(e.proj if e.found else np.inf)
    model.train()
    return {"val_add_s_10": pose_metrics.accuracy(adds, 0.1), "val_proj_5px": pose_metrics.accuracy(projs, 5.0),
            "val_pose_instances": len(adds)}


def plot_metrics(run: Path) -> Path:
    """Draw RUN/loss.png from RUN/metrics.jsonl; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in (Path(run) / "metrics.jsonl").read_text().splitlines() if line.strip()]
    train = [r for r in rows if r.get("kind") == "train"]
    val = [r for r in rows if r.get("kind") == "val"]
    fig, axes = plt.subplots(1, 2 if val else 1, figsize=(11 if val else 6, 4), squeeze=False)
    ax = axes[0, 0]
    for key in ("loss", "loss_vote", "loss_seg"):
        ax.plot([r["step"] for r in train], [r[key] for r in train], label=key)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_title("training loss")
    ax.legend()
    if val:
        ax = axes[0, 1]
        ax.plot([r["epoch"] for r in val], [r["val_kp_err_px"] for r in val], "o-", label="keypoint error (px)")
        ax.set_xlabel("epoch")
        ax.set_ylabel("pixels")
        ax2 = ax.twinx()
        ax2.plot([r["epoch"] for r in val], [r["val_iou"] for r in val], "s--", color="tab:green", label="IoU")
        ax2.set_ylim(0, 1)
        ax2.set_ylabel("IoU")
        ax.set_title("validation")
        ax.legend(loc="upper left")
        ax2.legend(loc="upper right")
    fig.tight_layout()
    out = Path(run) / "loss.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
