"""Where a command may write: the one guard of every output folder and file.

Every command that writes (``render``, ``truncate``, ``import``, ``export``,
``train``, ``evaluate``, ``predict``, ``stats``, ``preview``) asks
:func:`claim_output` (or :func:`claim_output_file`) before it writes its first
byte. The rules:

* An output never is, holds or lies inside an input of the command (the spec
  file, the meshes, the background folder, the source data set, ...).
* A plain file is never replaced by a folder, nor a folder by a file.
* An existing folder that is not empty is written into only when pvnet-data
  made it, as an output of the same kind: its marker says so (a data set's
  ``dataset.json``, a run's ``settings.json``, the :data:`MARKER` file of an
  export, a report, an evaluation or predictions).
* ``--overwrite`` replaces only what pvnet-data wrote there: a folder that also
  holds other files is refused, naming a few of them.

A refusal is an :class:`~pvnet_data.errors.OutputError` naming the path, why,
and what to do instead.
"""

from __future__ import annotations

import json
import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator

from pvnet_data.errors import OutputError

__all__ = ["MARKER", "DATASET", "RUN", "claim_output", "claim_output_file", "output_kind", "written_by_us",
           "remove_ours", "write_marker", "staged_output"]

#: The file that marks a folder pvnet-data wrote (exports, reports, evaluations,
#: predictions): its kind and the top-level names it wrote.
MARKER = ".pvnet-data-output.json"
#: Kinds whose marker is a file of their own instead of :data:`MARKER`.
DATASET, RUN = "data set", "training run"
_MANIFEST, _LOCK = "dataset.json", ".pvnet-data.lock"


def _few(names: Iterable[str], count: int = 4) -> str:
    names = sorted(names)
    shown = ", ".join(names[:count])
    return shown + (f" and {len(names) - count} more" if len(names) > count else "")


def output_kind(folder: Path) -> str | None:
    """The kind of pvnet-data output ``folder`` holds, by its marker; None for
    any other folder."""
    folder = Path(folder)
    if (folder / _MANIFEST).is_file():
        return DATASET
    if (folder / "settings.json").is_file() and any((folder / n).is_file() for n in
                                                    ("checkpoint.pt", "model.pt", "environment.json")):
        return RUN
    try:
        return str(json.loads((folder / MARKER).read_text())["kind"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def written_by_us(folder: Path, kind: str) -> set[str]:
    """The top-level names in ``folder`` that pvnet-data wrote as an output of ``kind``."""
    folder = Path(folder)
    if kind == DATASET:
        names = {_MANIFEST, _LOCK, "models"}
        try:
            names.update(json.loads((folder / _MANIFEST).read_text()).get("parts", {}))
        except (OSError, ValueError, AttributeError):
            pass
        return names | {p.name for p in folder.glob(f"{_MANIFEST}.tmp-*")}
    if kind == RUN:
        return {"settings.json", "environment.json", "checkpoint.pt", "model.pt", "metrics.jsonl", "loss.png",
                "eval"} | \
            {p.name for p in folder.glob("*.tmp-*")}
    try:
        return {MARKER, *json.loads((folder / MARKER).read_text())["entries"]}
    except (OSError, ValueError, KeyError, TypeError):
        return {MARKER}


def write_marker(folder: Path, kind: str, **info) -> None:
    """Mark ``folder`` as an output of ``kind`` holding what is in it now."""
    folder = Path(folder)
    entries = sorted(p.name for p in folder.iterdir() if p.name != MARKER)
    (folder / MARKER).write_text(json.dumps({"kind": kind, **info, "entries": entries}, indent=1) + "\n")


def _overlap(out: Path, inputs: Iterable[str | Path | None]) -> tuple[Path, str] | None:
    """The first input that ``out`` is, holds or lies inside, and how."""
    for given in inputs:
        if given is None:
            continue
        path = Path(given).resolve()
        if out == path:
            return path, "is"
        if path.is_relative_to(out):
            return path, "holds"
        if out.is_relative_to(path):
            return path, "lies inside"
    return None


def _check_inputs(out: Path, inputs, option: str) -> None:
    hit = _overlap(out, inputs)
    if hit is not None:
        path, how = hit
        what = "" if how == "is" else f" {path}"
        raise OutputError(out, f"{option} {how} the input{what} of this command; writing there would damage it "
                               f"(nothing was written): choose an {option} outside it")


def _check_parents(out: Path, option: str) -> None:
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(out, f"{option}: {parent} is a file, not a folder; choose another {option}")
            return


def claim_output(out: str | Path, kind: str, inputs: Iterable = (), overwrite: bool = False,
                 option: str = "--out", resumable: bool = False) -> bool:
    """Check that a command may write the folder ``out`` as an output of ``kind``.

    Args:
        out: the folder the command writes.
        kind: what it writes there (:data:`DATASET`, :data:`RUN`, ``export``, ...).
        inputs: the files and folders the command reads.
        overwrite: the user asked to replace an earlier output of this kind.
        option: how the user named ``out`` (``--out``, ``output.dir``), for messages.
        resumable: an earlier output of this kind may be continued without
            ``overwrite`` (the caller decides whether it is the same job).

    Returns:
        True when ``out`` holds an earlier output of ``kind`` (to resume or, with
        ``overwrite``, replace), False when it is absent or empty.

    Raises:
        OutputError: before anything is written, in every case the module's
        docstring lists.
    """
    out = Path(out).resolve()
    _check_inputs(out, inputs, option)
    _check_parents(out, option)
    if not out.exists():
        return False
    if not out.is_dir():
        raise OutputError(out, f"{option} is a file, not a folder; pvnet-data writes a folder there and never "
                               f"replaces a file{' (even with --overwrite)' if overwrite else ''}: choose another "
                               f"{option}")
    names = {p.name for p in out.iterdir()}
    if not names - {_LOCK}:
        return False
    found = output_kind(out)
    if found is None:
        raise OutputError(out, f"{option} exists and holds files pvnet-data did not write ({_few(names)}); "
                               f"refusing to write there{' even with --overwrite' if overwrite else ''}: choose "
                               f"a new or empty {option}")
    if found != kind:
        raise OutputError(out, f"{option} holds a pvnet-data {found}, not a {kind}; refusing to replace it"
                               f"{' even with --overwrite' if overwrite else ''}: choose another {option}")
    foreign = names - written_by_us(out, kind)
    if overwrite and foreign:
        raise OutputError(out, f"--overwrite replaces only what pvnet-data wrote, and {option} also holds "
                               f"{_few(foreign)}: move them away, or choose another {option} (nothing was written)")
    if not resumable and not overwrite:
        raise OutputError(out, f"{option} holds an earlier {kind}; pass --overwrite to replace it, or choose "
                               f"another {option}")
    return True


def remove_ours(out: str | Path, kind: str) -> None:
    """Delete what pvnet-data wrote in ``out`` as an output of ``kind``, nothing else."""
    out = Path(out)
    for name in sorted(written_by_us(out, kind) - {_LOCK, _MANIFEST}):
        path = out / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()
    (out / _MANIFEST).unlink(missing_ok=True)  # last: until it goes, the folder is still ours


def claim_output_file(out: str | Path, suffixes: tuple[str, ...], is_ours, inputs: Iterable = (),
                      overwrite: bool = False, option: str = "--out", what: str = "file") -> None:
    """Check that a command may write the file ``out``: it is not an input nor
    inside one, has one of ``suffixes``, is not a folder, and an existing file is
    replaced only with ``overwrite`` and only when ``is_ours(path)`` says
    pvnet-data wrote it."""
    out = Path(out).resolve()
    _check_inputs(out, inputs, option)
    _check_parents(out, option)
    if out.suffix.lower() not in suffixes:
        raise OutputError(out, f"{option}: expected a {' or '.join(suffixes)} file name for the {what}, got "
                               f"{out.name!r}")
    if out.is_dir():
        raise OutputError(out, f"{option} is a folder; expected the name of the {what} to write, e.g. "
                               f"{out / ('preview' + suffixes[0])}")
    if out.exists():
        if not is_ours(out):
            raise OutputError(out, f"{option} exists and is not a {what} pvnet-data wrote; refusing to replace it"
                                   f"{' even with --overwrite' if overwrite else ''}: choose another {option}")
        if not overwrite:
            raise OutputError(out, f"{option} holds an earlier {what}; pass --overwrite to replace it, or choose "
                                   f"another {option}")


@contextmanager
def staged_output(out: str | Path, overwrite: bool, inputs=(), kind: str = "export", **info) -> Iterator[Path]:
    """A fresh folder beside ``out`` to write an export (or another output of
    ``kind``) into, marked as ours (:func:`write_marker`,
    with ``info``) and renamed to ``out`` when the block ends without an error,
    removed when it raises, so that a refused or failed export leaves nothing
    behind. ``out`` is checked first (:func:`claim_output`):
    never an input nor inside one, never a file; an earlier output of ours is
    replaced only with ``overwrite``, anything else is refused."""
    out = Path(out)
    claim_output(out, kind, inputs, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        write_marker(tmp, kind, **info)
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
