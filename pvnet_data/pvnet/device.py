"""The ``--device`` of ``train``, ``evaluate`` and ``predict``: a torch device
that exists on this machine, or a :class:`PvnetDataError` saying why not,
before anything is read or written."""

from __future__ import annotations

import torch

from pvnet_data.errors import PvnetDataError

__all__ = ["default_device", "resolve_device"]

_EXPECTED = "expected cpu, cuda or cuda:N (N: a GPU's index)"


def default_device() -> str:
    """``cuda`` when torch sees a GPU, else ``cpu``."""
    return "cuda" if torch.cuda.is_available() else "cpu"


def resolve_device(name: str | torch.device | None, default: str | None = None) -> torch.device:
    """The torch device ``name`` (``cpu``, ``cuda``, ``cuda:1``; None: ``default``,
    or :func:`default_device` without one), checked to exist here.

    Raises:
        PvnetDataError: ``--device NAME: ...`` for a name torch does not know,
            a CUDA device on a torch built without CUDA or with no GPU visible,
            or a GPU index past the visible ones.
    """
    if name is None or (isinstance(name, str) and not name.strip()):
        name = default or default_device()
    text = str(name).strip()
    try:
        dev = torch.device(text.lower())
    except (RuntimeError, ValueError, TypeError):
        raise PvnetDataError(f"--device {text}: {_EXPECTED}, got {text!r}") from None
    if dev.type == "cpu":
        return dev
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            why = (f"torch {torch.__version__} built without CUDA" if torch.version.cuda is None
                   else f"no GPU visible to torch {torch.__version__} (CUDA {torch.version.cuda})")
            raise PvnetDataError(f"--device {text}: no CUDA device ({why}); use --device cpu")
        count = torch.cuda.device_count()
        if dev.index is not None and dev.index >= count:
            seen = "cuda:0" if count == 1 else f"cuda:0 to cuda:{count - 1}"
            raise PvnetDataError(f"--device {text}: only {count} CUDA device{'s' if count > 1 else ''} visible "
                                 f"({seen})")
        return dev
    if dev.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise PvnetDataError(f"--device {text}: no MPS device (Apple's GPU) here; use --device cpu")
        return dev
    raise PvnetDataError(f"--device {text}: {_EXPECTED}, got {text!r}")
