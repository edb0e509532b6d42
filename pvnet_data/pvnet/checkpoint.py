"""A run folder's torch files: RUN/checkpoint.pt (the whole training state, to
resume from) and RUN/model.pt (the weights and the class table, for evaluate and
predict).

Both are written atomically (a temporary file renamed into place) and hold only
what ``torch.load(..., weights_only=True)`` accepts: state dicts, tensors and
plain dicts, lists, numbers and strings. They are read that way too, so that
loading a run folder never executes pickled code; a file holding anything else
is refused with a :class:`PvnetDataError`.
"""

from __future__ import annotations

from pathlib import Path

import torch

from pvnet_data.errors import PvnetDataError
from pvnet_data.pvnet.data import ClassTable
from pvnet_data.pvnet.device import resolve_device
from pvnet_data.pvnet.model import PVNet
from pvnet_data.pvnet.torchfile import load_weights_only
from pvnet_data.store.files import atomic_path

__all__ = ["CHECKPOINT", "MODEL", "save_atomic", "load_weights_only", "save_checkpoint", "load_checkpoint",
           "restore_checkpoint", "save_model", "load_model"]

#: File names in a run folder.
CHECKPOINT = "checkpoint.pt"
MODEL = "model.pt"


def save_atomic(obj, path: str | Path) -> Path:
    """``torch.save`` ``obj`` to ``path`` through a temporary file renamed into place."""
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)
    return path


def save_checkpoint(run: str | Path, model, optimizer, scheduler, scaler, epoch: int, step: int,
                    settings: dict) -> Path:
    """Write RUN/checkpoint.pt: everything needed to go on after ``epoch``.

    Args:
        run: the run folder.
        model: the (unwrapped) model.
        optimizer, scheduler, scaler: the optimizer, learning-rate scheduler and
            gradient scaler, saved as their state dicts.
        epoch: the epoch just finished (0-based).
        step: optimizer steps so far.
        settings: the run's settings (plain JSON data).

    Returns:
        The path written.
    """
    ckpt = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
            "scaler": scaler.state_dict(), "epoch": epoch, "step": step, "torch_rng": torch.get_rng_state(),
            "settings": settings}
    return save_atomic(ckpt, Path(run) / CHECKPOINT)


def load_checkpoint(run: str | Path, device: str | torch.device = "cpu") -> dict:
    """RUN/checkpoint.pt as saved by :func:`save_checkpoint` (read weights-only)."""
    path = Path(run) / CHECKPOINT
    if not path.is_file():
        raise PvnetDataError(f"{run}: --resume: no {CHECKPOINT} here to resume from")
    ckpt = load_weights_only(path, device, what="pvnet-data checkpoint")
    missing = [k for k in ("model", "optimizer", "scheduler", "scaler", "epoch", "step", "torch_rng") if k not in ckpt]
    if missing:
        raise PvnetDataError(f"{path}: not a pvnet-data checkpoint (no {', '.join(missing)} in it)")
    return ckpt


def restore_checkpoint(ckpt: dict, model, optimizer, scheduler, scaler) -> tuple[int, int]:
    """Load a checkpoint's states into the training objects and the torch RNG.

    Returns:
        ``(start_epoch, step)``: the epoch to start with and the steps so far.
    """
    model.load_state_dict(ckpt["model"])
    optimizer.load_state_dict(ckpt["optimizer"])
    scheduler.load_state_dict(ckpt["scheduler"])
    scaler.load_state_dict(ckpt["scaler"])
    torch.set_rng_state(ckpt["torch_rng"].cpu())
    return ckpt["epoch"] + 1, ckpt["step"]


def save_model(run: str | Path, model, classes: ClassTable, epoch: int, input_size) -> Path:
    """Write RUN/model.pt: the weights, the class table, the epoch and the training
    input size ``[height, width]``; returns its path."""
    return save_atomic({"model": model.state_dict(), "classes": classes.to_json(), "epoch": epoch,
                        "input_size": list(input_size)}, Path(run) / MODEL)


def load_model(run: str | Path, device: str | torch.device = "cpu") -> tuple[PVNet, ClassTable]:
    """The trained model of a run folder (or a model.pt file) and its class table.

    Returns:
        ``(model, classes)``: the model on ``device`` in eval mode, and its
        :class:`ClassTable`.
    """
    path = Path(run)
    if not path.exists():
        raise PvnetDataError(f"{path}: no such run folder or model file (expected a run folder of pvnet-data "
                             f"train, or its {MODEL})")
    path = path / MODEL if path.is_dir() else path
    if not path.is_file():
        raise PvnetDataError(f"{path}: no trained model here (expected RUN/{MODEL} from pvnet-data train)")
    dev = resolve_device(device)
    state = load_weights_only(path, dev)
    if "model" not in state or "classes" not in state:
        keys = ", ".join(map(str, list(state)[:6])) or "none"
        raise PvnetDataError(f"{path}: not a pvnet-data model file (expected its weights and class table; its "
                             f"keys: {keys})")
    try:
        classes = ClassTable.from_json(state["classes"])
        model = PVNet(classes.num_classes, classes.num_keypoints)
        model.load_state_dict(state["model"])
    except Exception as exc:  # a class table or weights of another shape
        why = " ".join(str(exc).split()) or type(exc).__name__
        raise PvnetDataError(f"{path}: not a pvnet-data model file (its weights and class table do not fit the "
                             f"model: {why[:240]}{'...' if len(why) > 240 else ''})") from None
    return model.to(dev).eval(), classes
