"""Feeding the trainer: one long-lived DataLoader for all epochs.

* :class:`EpochBatches` is the batch sampler: each epoch a permutation seeded
  by ``(seed, epoch)`` (this process's share of it under DDP, cut to
  ``steps_per_epoch`` batches), yielding ``(epoch, index)`` pairs so that
  persistent workers, which keep their own copy of the data set, seed each
  crop's augmentation by ``(seed, epoch, index)`` without being told the epoch.
* :class:`Batched` makes a whole batch in a worker (``__getitems__``): it
  allocates the batch tensors once, in shared memory inside a worker, and has
  :meth:`PVNetData.fill` write each crop into its row, so that there is no
  per-sample tensor and no collate copy. A batch is compact (uint8 image,
  mask and labels, and each instance's keypoints); the vector targets are
  made from it on the device (:func:`pvnet_data.pvnet.targets.batch_targets`).
* :func:`make_loader` puts them together: ``persistent_workers`` (workers start
  once, not every epoch), ``prefetch_factor`` and ``pin_memory`` on CUDA.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["EpochBatches", "Batched", "empty_batch", "make_loader", "shutdown_loader", "epoch_order"]


def epoch_order(n: int, seed: int, epoch: int, rank: int = 0, world: int = 1, limit: int | None = None) -> np.ndarray:
    """The sample order of an epoch: a permutation seeded by ``(seed, epoch)``,
    this process's share of it, the first ``limit`` of that."""
    order = np.random.default_rng([seed, epoch]).permutation(n)[rank::world]
    return order[:limit] if limit else order


class EpochBatches(torch.utils.data.Sampler):
    """Batches of ``(epoch, index)`` pairs for the epoch set by :meth:`set_epoch`.

    Args:
        n: the data set's length.
        batch_size: samples per batch (the last batch may be smaller).
        seed: the run's seed.
        rank, world: this process's place under DDP.
        steps_per_epoch: cap on the batches of an epoch (None: all).
    """

    def __init__(self, n: int, batch_size: int, seed: int, rank: int = 0, world: int = 1,
                 steps_per_epoch: int | None = None):
        self.n, self.batch_size, self.seed, self.rank, self.world = n, batch_size, seed, rank, world
        self.limit = steps_per_epoch * batch_size if steps_per_epoch else None
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def order(self) -> np.ndarray:
        return epoch_order(self.n, self.seed, self.epoch, self.rank, self.world, self.limit)

    def __iter__(self):
        order = self.order().tolist()
        for k in range(0, len(order), self.batch_size):
            yield [(self.epoch, i) for i in order[k:k + self.batch_size]]

    def __len__(self) -> int:
        return -(-len(self.order()) // self.batch_size)


def _new_tensor(shape, dtype, shared: bool) -> torch.Tensor:
    """A zeroed tensor; in shared memory when ``shared`` (in a worker, so that
    sending it to the main process copies nothing; fresh shared memory is zero)."""
    if not shared:
        return torch.zeros(shape, dtype=dtype)
    numel = int(np.prod(shape))
    storage = torch.UntypedStorage._new_shared(numel * torch.empty(0, dtype=dtype).element_size())
    typed = torch.TypedStorage(wrap_storage=storage, dtype=dtype, _internal=True)
    return torch.empty(0, dtype=dtype).set_(typed).view(*shape)


def empty_batch(n: int, num_keypoints: int, input_size, max_instances: int = 1, shared: bool = False) -> dict:
    """The batch tensors :meth:`PVNetData.fill` writes into: ``image`` (n, H, W, 3)
    uint8, ``mask`` (n, H, W) uint8 (0 background, i + 1 instance i), ``label``
    (n, H, W) uint8 (0 background, c + 1 class c), ``instance_keypoints``
    (n, max_instances, K+1, 2) float64 (NaN rows for no instance), ``keypoints``
    (n, K+1, 2) float32 (the first instance's), ``class`` (n,) int64.

    The vector targets are not in it: at (K+1) x 2 float32 channels a pixel they
    would be nearly 20 times the bytes of the rest, to make, share between
    processes and copy to the GPU; :func:`pvnet_data.pvnet.targets.batch_targets`
    makes them from ``mask`` and ``instance_keypoints`` where the batch goes."""
    H, W = input_size
    return {"image": _new_tensor((n, H, W, 3), torch.uint8, shared),
            "mask": _new_tensor((n, H, W), torch.uint8, shared),
            "label": _new_tensor((n, H, W), torch.uint8, shared),
            "instance_keypoints": _new_tensor((n, max_instances, num_keypoints, 2), torch.float64, shared),
            "keypoints": _new_tensor((n, num_keypoints, 2), torch.float32, shared),
            "class": _new_tensor((n,), torch.int64, shared)}


class Batched(torch.utils.data.Dataset):
    """A :class:`~pvnet_data.pvnet.data.PVNetData` that makes whole batches: the
    DataLoader calls ``__getitems__`` with a batch's indices; pass
    :func:`_as_is` as its ``collate_fn``."""

    def __init__(self, data):
        self.data = data

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, i):
        return self.data[i]

    def __getitems__(self, indices) -> dict:
        shared = torch.utils.data.get_worker_info() is not None
        out = empty_batch(len(indices), self.data.classes.num_keypoints, self.data.input_size,
                          self.data.max_instances, shared)
        for b, i in enumerate(indices):
            self.data.fill(i, out, b)
        return out


def _as_is(batch):
    return batch


def make_loader(data, batch_size: int, workers: int, seed: int = 0, rank: int = 0, world: int = 1,
                steps_per_epoch: int | None = None, prefetch_factor: int = 4, pin_memory: bool = False,
                batches: EpochBatches | None = None) -> torch.utils.data.DataLoader:
    """The one DataLoader of a run: call ``loader.batch_sampler.set_epoch(e)``
    before iterating epoch ``e``.

    Args:
        data: the :class:`~pvnet_data.pvnet.data.PVNetData`.
        batch_size, seed, rank, world, steps_per_epoch: see :class:`EpochBatches`.
        workers: worker processes (0: in this process); they persist across epochs.
        prefetch_factor: batches each worker makes ahead.
        pin_memory: page-locked batches (for CUDA).
        batches: another batch sampler (e.g. a fixed list of index lists).
    """
    sampler = batches if batches is not None else EpochBatches(len(data), batch_size, seed, rank, world,
                                                               steps_per_epoch)
    if data.classes.num_classes > 254:
        raise ValueError(f"{data.classes.num_classes} classes: the batch's uint8 labels hold at most 254")
    # Counted here once, before the workers take their copies of the data set.
    if data.max_instances > 255:
        raise ValueError(f"a sample holds {data.max_instances} instances; the batch's uint8 mask holds at most 255")
    extra = dict(persistent_workers=True, prefetch_factor=prefetch_factor) if workers > 0 else {}
    return torch.utils.data.DataLoader(Batched(data), batch_sampler=sampler, num_workers=workers,
                                       collate_fn=_as_is, pin_memory=pin_memory, **extra)


def shutdown_loader(loader) -> None:
    """Stop a loader's persistent workers now (they would otherwise wait for
    the next epoch until the interpreter exits)."""
    it = getattr(loader, "_iterator", None)
    if it is not None and hasattr(it, "_shutdown_workers"):
        it._shutdown_workers()
