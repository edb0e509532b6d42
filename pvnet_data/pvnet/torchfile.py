"""Reading torch files safely: ``torch.load(..., weights_only=True)`` only, and
every failure as a :class:`PvnetDataError` naming the file (see
:func:`load_weights_only`)."""

from __future__ import annotations

import pickle
import re
import warnings
from pathlib import Path

import torch

from pvnet_data.errors import PvnetDataError
from pvnet_data.pvnet.device import resolve_device

__all__ = ["load_weights_only", "first_line"]


def load_weights_only(path: str | Path, device: str | torch.device = "cpu", what: str = "pvnet-data model file",
                      option: str | None = None) -> dict:
    """A torch file's contents, read with ``weights_only=True``: no pickled object
    other than tensors and plain data is executed. A file that is not a torch
    file, or one holding anything else, raises :class:`PvnetDataError`:
    ``PATH: not a WHAT (why)`` (``PATH: OPTION: not a WHAT (why)`` with
    ``option``). Such a file is refused, never loaded another way: the message
    never advises loading it with ``weights_only=False``, which would run
    whatever code it holds."""
    path = Path(path)
    where = f"{path}: {option}: " if option else f"{path}: "
    dev = resolve_device(device)
    if not path.exists():
        raise PvnetDataError(f"{where}no such file")
    if not path.is_file():
        raise PvnetDataError(f"{where}expected a file, found a folder")
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as exc:
        raise PvnetDataError(f"{where}cannot read it ({exc.strerror})") from None
    # torch.save writes a zip archive (its older format: a pickle, protocol 2).
    if head != b"PK\x03\x04" and head[:2] != b"\x80\x02":
        raise PvnetDataError(f"{where}not a {what} (not a file that torch.save writes)")
    try:
        with warnings.catch_warnings():  # torch's warnings about pickle protocols: the message below says it all
            warnings.simplefilter("ignore")
            state = torch.load(path, map_location=dev, weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"GLOBAL (\S+)", str(exc))
        held = f"a pickled {found[1]} object" if found else "pickled data other than tensors and plain values"
        raise PvnetDataError(f"{where}not a {what} (it holds {held}, which pvnet-data never writes and "
                             "does not load: loading it could run code it holds)") from None
    except Exception as exc:  # torch's readers: RuntimeError, KeyError, EOFError, ValueError ...
        raise PvnetDataError(f"{where}not a {what} (a damaged or foreign torch file: {first_line(exc)})") from None
    if not isinstance(state, dict):
        raise PvnetDataError(f"{where}not a {what} (expected a dict of weights and settings, found a "
                             f"{type(state).__name__})")
    return state


def first_line(exc: BaseException) -> str:
    """What an exception says, short: its first sentence, without a C++ location
    such as ``[enforce fail at inline_container.cc:180] .``."""
    text = re.sub(r"^\[enforce fail at [^]]*\]\s*\.?\s*", "", str(exc).strip())
    text = text.splitlines()[0] if text else type(exc).__name__
    return re.split(r"(?<=[^.])\. (?=[A-Z])", text, maxsplit=1)[0].rstrip(".")[:200]
