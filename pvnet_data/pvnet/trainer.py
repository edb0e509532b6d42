"""The training loop: :class:`Trainer` runs the epochs and steps and calls the
hooks (:mod:`pvnet_data.pvnet.hooks`); :func:`pvnet_loss` is PVNet's loss.
:func:`pvnet_data.pvnet.train.train` sets them up."""

from __future__ import annotations

import time

import torch
import torch.distributed
import torch.nn.functional as F

from pvnet_data.progress import progress_bar
from pvnet_data.pvnet.data import PVNetData
from pvnet_data.pvnet.hooks import Hook
from pvnet_data.pvnet.loader import make_loader, shutdown_loader
from pvnet_data.pvnet.model import normalize
from pvnet_data.pvnet.targets import batch_targets
from pvnet_data.spec import TrainSpec

__all__ = ["pvnet_loss", "Trainer"]


def pvnet_loss(seg, vertex, label, target):
    """PVNet's loss: smooth L1 on the vectors of each object pixel (the channels
    of its class), normalized per image by its object pixels, and softmax
    cross-entropy on the labels.

    Returns:
        ``(loss, loss_vote, loss_seg)``, with ``loss = loss_vote + loss_seg``.
    """
    loss_seg = F.cross_entropy(seg, label)
    B, C, K, _, H, W = vertex.shape
    obj = (label > 0).to(vertex.dtype)
    cls = (label - 1).clamp_min(0)
    idx = cls[:, None, None, None].expand(B, 1, K, 2, H, W)
    pred = vertex.gather(1, idx)[:, 0]  # (B, K, 2, H, W)
    diff = F.smooth_l1_loss(pred, target, reduction="none", beta=1.0) * obj[:, None, None]
    per_image = diff.sum((1, 2, 3, 4)) / (obj.sum((1, 2)).clamp_min(1.0) * K * 2)
    loss_vote = per_image.mean()
    return loss_vote + loss_seg, loss_vote, loss_seg


class Trainer:
    """Runs the epochs and steps and calls the hooks (see :mod:`pvnet_data.pvnet.hooks`).

    Args:
        model: the PVNet (unwrapped; what is saved).
        optimizer, scheduler, scaler: its optimizer, learning-rate scheduler
            (stepped once an epoch) and gradient scaler.
        data: the training :class:`PVNetData`.
        spec: the :class:`TrainSpec` (epochs, batch size, steps per epoch,
            workers, seed).
        device: where the model is.
        dist: this process's :class:`Dist`.
        hooks: the hooks, called in this order.
        net: the module to train through (``model`` wrapped in
            DistributedDataParallel), ``model`` when None.
        start_epoch, step: where to start (after a resume).
        amp_dtype: autocast to this dtype (torch.bfloat16 or torch.float16; None: off).
        channels_last: feed the images in channels-last memory format (None:
            on CUDA, where cuDNN's convolutions are faster so; a CPU can run it
            too, as the tests do).
        progress: show a progress bar (rank 0).
        prefetch_factor: batches each loader worker makes ahead.

    The one DataLoader (:func:`pvnet_data.pvnet.loader.make_loader`) lives for
    the whole run, its workers persistent; each epoch its sampler is set to the
    epoch's order. ``data_wait`` and ``step_time`` are the last step's seconds
    waiting for its batch and in all.
    """

    def __init__(self, model, optimizer, scheduler, scaler, data: PVNetData, spec: TrainSpec, device: torch.device,
                 dist, hooks: list[Hook], net=None, start_epoch: int = 0, step: int = 0,
                 amp_dtype=None, progress: bool = True, prefetch_factor: int = 4, channels_last: bool | None = None):
        self.model, self.optimizer, self.scheduler, self.scaler = model, optimizer, scheduler, scaler
        self.net = model if net is None else net
        self.data, self.spec, self.device, self.dist, self.hooks = data, spec, device, dist, hooks
        self.epochs, self.world = spec.epochs, dist.world
        self.start_epoch, self.epoch, self.step = start_epoch, start_epoch, step
        self.amp_dtype, self.progress, self.prefetch_factor = amp_dtype, progress, prefetch_factor
        self.channels_last = device.type == "cuda" if channels_last is None else channels_last
        self.last: dict[str, float] = {}
        self.batch_images = 0
        self.data_wait = self.step_time = 0.0
        self._loader = None

    def _call(self, name: str) -> None:  # the hooks, in order
        for hook in self.hooks:
            getattr(hook, name)(self)

    def run(self) -> None:
        """All the epochs from ``start_epoch``; ``after_train`` also on failure."""
        try:
            self._call("before_train")
            for epoch in range(self.start_epoch, self.epochs):
                self.epoch = epoch
                self.run_epoch()
        finally:
            self.after_train_cleanup()
            self._call("after_train")

    def loader(self, epoch: int) -> torch.utils.data.DataLoader:
        """The run's loader, set to the epoch's batches: a permutation seeded by
        (seed, epoch), this process's share of it, cut to ``steps_per_epoch``
        batches (the order of one DataLoader per epoch, without its start-up)."""
        spec = self.spec
        if self._loader is None:
            self._loader = make_loader(self.data, spec.batch_size, spec.workers, spec.seed, self.dist.rank,
                                       self.dist.world, spec.steps_per_epoch, self.prefetch_factor,
                                       pin_memory=self.device.type == "cuda")
        self.data.epoch = epoch
        self._loader.batch_sampler.set_epoch(epoch)
        return self._loader

    def run_epoch(self) -> None:
        loader = self.loader(self.epoch)
        bar = progress_bar(total=len(loader), desc=f"epoch {self.epoch + 1}/{self.epochs}", unit="batch",
                   disable=not (self.progress and self.dist.main), dynamic_ncols=True)
        self._call("before_epoch")
        it = iter(loader)
        t0 = time.perf_counter()
        while True:
            try:
                batch = next(it)
            except StopIteration:
                break
            self.data_wait = time.perf_counter() - t0
            self.run_step(batch)
            now = time.perf_counter()
            self.step_time, t0 = now - t0, now
            bar.update()
            bar.set_postfix(loss=f"{self.last['loss']:.4f}", vote=f"{self.last['loss_vote']:.4f}",
                            seg=f"{self.last['loss_seg']:.4f}")
            self._call("after_step")
            t0 = time.perf_counter()  # hooks' time is neither waiting nor stepping
        bar.close()
        self.scheduler.step()
        if self.dist.world > 1:
            torch.distributed.barrier()
        self._call("after_epoch")

    def run_step(self, batch: dict) -> None:
        """One optimizer step on ``batch``."""
        dev = self.device
        image = normalize(batch["image"].to(dev, non_blocking=True))
        if self.channels_last:
            image = image.contiguous(memory_format=torch.channels_last)
        targets = batch_targets(batch, dev)  # vector targets made on the device, not carried from the workers
        label, target = targets["label"], targets["vertex"]
        with torch.autocast(dev.type, dtype=self.amp_dtype or torch.float16, enabled=self.amp_dtype is not None):
            seg, vertex = self.net(image)
        loss, loss_vote, loss_seg = pvnet_loss(seg.float(), vertex.float(), label, target)
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        self.scaler.step(self.optimizer)
        self.scaler.update()
        self.step += 1
        self.batch_images = image.shape[0]
        self.last = {"loss": loss.item(), "loss_vote": loss_vote.item(), "loss_seg": loss_seg.item()}

    def after_train_cleanup(self) -> None:
        """Stop the loader's workers (persistent: they would otherwise wait for the next epoch)."""
        shutdown_loader(self._loader)
        self._loader = None
