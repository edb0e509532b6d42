"""Training PVNet: a short loop with hooks (:mod:`pvnet_data.pvnet.hooks` writes
checkpoints, JSON-lines metrics, validation on held-out data and the loss plot),
resumption, mixed precision on a GPU and DistributedDataParallel under torchrun.

Layout of a run folder::

    RUN/settings.json      what was asked (train settings, data sets and their hashes, classes)
    RUN/environment.json   Python, torch, device, pvnet-data version, command line
    RUN/checkpoint.pt      the latest epoch: model, optimizer, scheduler, RNG states
    RUN/model.pt           the latest weights with the class table, for evaluate and predict
    RUN/metrics.jsonl      one JSON object per logged step and per validation
    RUN/loss.png           the loss curves (and validation metrics)
"""

from __future__ import annotations

import json
import os
import platform
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed

from pvnet_data import __version__
from pvnet_data.errors import PvnetDataError, SpecError
from pvnet_data.pvnet import checkpoint
from pvnet_data.pvnet.data import ClassTable, PVNetData, class_table, split_items
from pvnet_data.pvnet.device import resolve_device
from pvnet_data.pvnet.hooks import CheckpointHook, Hook, MetricsLog, PlotHook, ValidationHook
from pvnet_data.pvnet.model import PVNet, load_backbone_weights
from pvnet_data.pvnet.settings import OPTIONS, option_error, run_settings, validate_train_spec
from pvnet_data.pvnet.trainer import Trainer, pvnet_loss
from pvnet_data.spec import TrainSpec
from pvnet_data.store.dataset import dataset_root, open_dataset
from pvnet_data.store.files import write_json_atomic
from pvnet_data.store.outputs import RUN, claim_output

__all__ = ["RESUME_CHANGEABLE", "OPTIONS", "RunFinished", "pvnet_loss", "Dist", "Trainer", "train", "run_settings",
           "train_from_spec", "resume"]

#: Train settings that may change when a run is resumed.
RESUME_CHANGEABLE = ("epochs", "workers")


class RunFinished(PvnetDataError):
    """``--resume`` of a run that has trained all its epochs: there is nothing to
    do, and nothing in the run folder is touched."""

    def __init__(self, run: str | Path, epochs: int):
        self.run, self.epochs = run, epochs
        super().__init__(f"{run}: the run is finished, at epoch {epochs} of {epochs}; nothing to resume. To train "
                         f"on, add epochs: pvnet-data train --resume {run} --epochs M, with M > {epochs}")

    def __reduce__(self):
        return type(self), (self.run, self.epochs)


@dataclass
class Dist:
    """This process's place under torchrun (one process, rank 0, without it)."""
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def _setup_distributed(device_arg: str | None) -> tuple[Dist, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1:
        local = int(os.environ.get("LOCAL_RANK", "0"))
        use_cuda = resolve_device(device_arg).type == "cuda" if device_arg else torch.cuda.is_available()
        torch.distributed.init_process_group(backend="nccl" if use_cuda else "gloo")
        device = torch.device(f"cuda:{local}") if use_cuda else torch.device("cpu")
        if use_cuda:
            torch.cuda.set_device(device)
        return Dist(torch.distributed.get_rank(), world, local), device
    return Dist(), resolve_device(device_arg)


def _environment(device) -> dict:
    env = {"python": sys.version.split()[0], "platform": platform.platform(), "torch": torch.__version__,
           "numpy": np.__version__, "pvnet_data": __version__, "device": str(device), "argv": sys.argv,
           "threads": torch.get_num_threads()}
    if device.type == "cuda":
        env["gpu"] = torch.cuda.get_device_name(device)
    return env


def _check_run_folder(out: Path, settings: dict, resume: bool) -> None:
    """A new run needs a folder without a run; a resumed one, its checkpoint and
    the same settings except :data:`RESUME_CHANGEABLE`."""
    # Never into a data set it reads, a file, or a folder of the user's (pvnet_data.store.outputs).
    has_run = claim_output(out, RUN, [dataset_root(p) for p in (*settings["data"], *settings["val"])],
                           resumable=True)
    if not resume:
        if (out / checkpoint.CHECKPOINT).exists():
            raise PvnetDataError(f"{out}: holds a run already; pass --resume to continue it, or choose another --out")
        if (out / checkpoint.MODEL).exists():
            raise PvnetDataError(f"{out}: holds a trained model ({checkpoint.MODEL}) without its checkpoint; "
                                 "choose another --out")
        if has_run:  # a run stopped before its first checkpoint: nothing to resume, started again afresh
            for name in ("metrics.jsonl", "loss.png"):
                (out / name).unlink(missing_ok=True)
        return
    if not (out / checkpoint.CHECKPOINT).is_file():
        raise PvnetDataError(f"{out}: --resume: no checkpoint.pt here to resume from")
    saved = json.loads((out / "settings.json").read_text())
    changed = [k for k in ("data", "val") if saved[k] != settings[k]] + \
        [k for k, v in settings["train"].items() if k not in RESUME_CHANGEABLE and saved["train"].get(k) != v]
    if changed:
        raise PvnetDataError(f"{out}: --resume: the run was started with other settings ({', '.join(changed)}); "
                             "resume with the same ones or start a new --out")


def _build_data(spec: TrainSpec, data_paths, val_paths, out: Path,
                settings: dict) -> tuple[PVNetData, PVNetData | None, ClassTable]:
    """Open the data sets, split off the held-out share and record both in ``settings``.

    Returns:
        ``(train_data, val_data, classes)``; ``val_data`` is None without
        validation sets and without a held-out share.
    """
    datasets = [open_dataset(p) for p in data_paths]
    val_sets = [open_dataset(p) for p in val_paths]
    for ds in datasets + val_sets:  # every shard against its checksum now, not in a loader worker mid-epoch;
        for _, _, reader in ds.shards():  # the workers inherit the result
            reader.check()
    classes = class_table(datasets + val_sets)
    items, held = split_items(datasets, spec.val_fraction, spec.seed)
    if val_sets:
        val_data = PVNetData(val_sets, [(d, j) for d, ds in enumerate(val_sets) for j in range(len(ds))], classes,
                             spec.input_size, None, spec.seed)
    elif held:
        val_data = PVNetData(datasets, held, classes, spec.input_size, None, spec.seed)
    else:
        val_data = None
    if not items:
        raise PvnetDataError(f"{data_paths[0] if data_paths else out}: no training samples")
    train_data = PVNetData(datasets, items, classes, spec.input_size, spec.augment, spec.seed)
    settings["classes"] = classes.to_json()
    settings["data_hashes"] = [ds.manifest.spec_hash for ds in datasets]
    settings["val_hashes"] = [ds.manifest.spec_hash for ds in val_sets]
    settings["num_train"], settings["num_val"] = len(items), len(val_data) if val_data else 0
    return train_data, val_data, classes


def _build_model(spec: TrainSpec, classes: ClassTable, dev: torch.device):
    """The model (seeded), its optimizer, scheduler and gradient scaler; on CUDA
    channels_last, and with ``amp`` bfloat16 autocast where the GPU has it, else
    float16 with a gradient scaler.

    Returns:
        ``(model, optimizer, scheduler, scaler, amp_dtype)``.
    """
    torch.manual_seed(spec.seed)
    model = PVNet(classes.num_classes, classes.num_keypoints)
    if spec.backbone_weights is not None:
        load_backbone_weights(model, spec.backbone_weights)
    model.to(dev)
    if dev.type == "cuda":
        model.to(memory_format=torch.channels_last)
        torch.backends.cudnn.benchmark = True
    optimizer = torch.optim.Adam(model.parameters(), lr=spec.lr, weight_decay=spec.weight_decay)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=spec.lr_step_epochs, gamma=spec.lr_gamma)
    amp_dtype = None
    if spec.amp and dev.type == "cuda":
        amp_dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    scaler = torch.amp.GradScaler("cuda", enabled=amp_dtype == torch.float16)
    return model, optimizer, scheduler, scaler, amp_dtype


def _main_hooks(out: Path, spec: TrainSpec, settings: dict, classes: ClassTable, val_data,
                progress: bool) -> list[Hook]:
    """Rank 0's hooks: metrics log, checkpoints, validation, plot."""
    log = MetricsLog(out / "metrics.jsonl", spec.log_every)
    hooks: list[Hook] = [log, CheckpointHook(out, settings, classes, spec.input_size)]
    if val_data is not None:
        hooks.append(ValidationHook(val_data, classes, spec, log, progress))
    return hooks + [PlotHook(out)]


def train(train_spec: TrainSpec, data_paths: list[Path], val_paths: list[Path], out: Path, resume: bool = False,
          device: str | None = None, progress: bool = True, compile: bool = False,
          prefetch_factor: int = 4) -> Path:
    """Train PVNet on ``data_paths`` (data set folders or parts), validating on
    ``val_paths`` or on a held-out share of the data (never on training images).

    Args:
        train_spec: the train settings.
        data_paths: data sets (or parts) to train on.
        val_paths: data sets to validate on (may be empty).
        out: the run folder.
        resume: continue the run in ``out`` from its checkpoint (the same
            settings except :data:`RESUME_CHANGEABLE`); :class:`RunFinished`
            when it has trained ``train_spec.epochs`` already.
        device: ``cpu``, ``cuda``, ``cuda:1``; default cuda when there is one
            (under torchrun, each process's local GPU).
        progress: progress bars and validation lines on stderr.
        compile: train through ``torch.compile`` of the model.
        prefetch_factor: batches each DataLoader worker makes ahead.

    Returns:
        ``out``.
    """
    dist_info, dev = _setup_distributed(device)
    try:
        out = Path(out)
        settings = {"train": train_spec.model_dump(mode="json"), "data": [str(p) for p in data_paths],
                    "val": [str(p) for p in val_paths]}
        _check_run_folder(out, settings, resume)
        ckpt = checkpoint.load_checkpoint(out, dev) if resume else None
        if ckpt is not None:
            _check_epochs_left(out, int(ckpt["epoch"]) + 1, train_spec.epochs)
        train_data, val_data, classes = _build_data(train_spec, data_paths, val_paths, out, settings)
        model, optimizer, scheduler, scaler, amp_dtype = _build_model(train_spec, classes, dev)
        start_epoch, step = 0, 0
        if ckpt is not None:
            start_epoch, step = checkpoint.restore_checkpoint(ckpt, model, optimizer, scheduler, scaler)
        net = model
        if dist_info.world > 1:
            net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda"
                                                            else None)
        if compile:
            net = torch.compile(net)
        hooks: list[Hook] = []
        if dist_info.main:
            out.mkdir(parents=True, exist_ok=True)
            write_json_atomic(out / "settings.json", settings)
            write_json_atomic(out / "environment.json", _environment(dev))
            hooks = _main_hooks(out, train_spec, settings, classes, val_data, progress)
        Trainer(model, optimizer, scheduler, scaler, train_data, train_spec, dev, dist_info, hooks, net=net,
                start_epoch=start_epoch, step=step, amp_dtype=amp_dtype, progress=progress,
                prefetch_factor=prefetch_factor).run()
    finally:
        if dist_info.world > 1:
            torch.distributed.destroy_process_group()
    return out


def _check_epochs_left(run: Path, done: int, epochs: int) -> None:
    """A resumed run must have epochs left: :class:`RunFinished` when it has
    trained ``epochs``, an error naming ``--epochs`` when it has trained more."""
    if done == epochs:
        raise RunFinished(run, done)
    if done > epochs:
        raise PvnetDataError(f"--epochs {epochs}: the run in {run} has trained {done} epochs already; to train on, "
                             f"give more: pvnet-data train --resume {run} --epochs M, with M > {done}")


def train_from_spec(out, spec_file=None, overrides=(), data=None, val=None, options: dict | None = None,
                    device: str | None = None, progress: bool = True, **run_options) -> Path:
    """Start a new run with the settings of :func:`run_settings`.

    Args:
        out: the run folder.
        spec_file, overrides, data, val, options: see :func:`run_settings`.
        device, progress, run_options: see :func:`train` (``compile``, ``prefetch_factor``).

    Returns:
        ``out``.
    """
    spec, data_paths, val_paths = run_settings(spec_file, overrides, data, val, options)
    return train(spec, data_paths, val_paths, Path(out), device=device, progress=progress, **run_options)


def resume(run, options: dict | None = None, device: str | None = None, progress: bool = True,
           **run_options) -> Path:
    """Continue the run in ``run`` with its saved settings and data sets; returns
    ``run``. ``options``: what the caller was given (None or empty for not
    given); :data:`RESUME_CHANGEABLE` settings are applied, any other (train
    settings, ``data``, ``val``, ``spec``, ``set``...) is refused with a
    :class:`PvnetDataError` naming them, never dropped.

    Raises:
        RunFinished: the run has trained all its epochs (nothing is written);
            give more ``epochs`` to train on.
        PvnetDataError: ``epochs`` below the epochs trained, or anything else
            that is the user's to fix.
    """
    run = Path(run)
    given = {k: v for k, v in (options or {}).items() if v is not None and v != [] and v != ()}
    refused = [k for k in given if k not in RESUME_CHANGEABLE]
    if refused:
        raise PvnetDataError(f"{run}: --resume continues the run with its saved settings; only "
                             f"{' and '.join(RESUME_CHANGEABLE)} can change, not {', '.join(refused)} "
                             "(start a new --out to train with other settings)")
    path = run / "settings.json"
    if not path.is_file():
        raise PvnetDataError(f"{run}: --resume: no settings.json here (not a pvnet-data run folder)")
    try:
        saved = json.loads(path.read_text())
        saved_train, saved["data"], saved["val"] = dict(saved["train"]), list(saved["data"]), list(saved["val"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise PvnetDataError(f"{path}: not the settings of a pvnet-data run ({type(exc).__name__}: {exc})") from None

    def blame(field, message):
        return option_error(field, message, given) or SpecError(path, f"train.{field}", message)

    spec = validate_train_spec({**saved_train, **given}, blame)
    return train(spec, [Path(p) for p in saved["data"]], [Path(p) for p in saved["val"]], run, resume=True,
                 device=device, progress=progress, **run_options)
