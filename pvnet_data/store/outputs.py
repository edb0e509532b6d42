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
import re
import shutil
from contextlib import contextmanager
from fnmatch import fnmatch
from pathlib import Path
from typing import Iterable, Iterator

from pvnet_data.errors import OutputError
from pvnet_data.store.lock import pid_alive

__all__ = ["MARKER", "DATASET", "RUN", "claim_output", "claim_output_file", "output_kind", "foreign_files",
           "remove_ours", "write_marker", "staged_output"]

#: The file that marks a folder pvnet-data wrote (exports, reports, evaluations,
#: predictions): its kind and every file it wrote there.
MARKER = ".pvnet-data-output.json"
#: Kinds whose marker is a file of their own instead of :data:`MARKER`.
DATASET, RUN = "data set", "training run"
_MANIFEST, _LOCK = "dataset.json", ".pvnet-data.lock"
#: The files of a training run (pvnet_data.pvnet.train), at the top of its folder.
_RUN_FILES = ("settings.json", "environment.json", "checkpoint.pt", "model.pt", "metrics.jsonl", "loss.png")
_EARLIER = {"export": "an earlier export", "report": "an earlier report", "evaluation": "an earlier evaluation",
            "predictions": "earlier predictions", DATASET: "an earlier data set", RUN: "an earlier training run"}
_NOUNS = {"export": "an export", "report": "a report", "evaluation": "an evaluation", "predictions": "predictions",
          DATASET: "a data set", RUN: "a training run"}


def _noun(kind: str) -> str:
    return _NOUNS.get(kind, f"a {kind}")


def _few(names: Iterable[str], count: int = 4) -> str:
    names = sorted(names)
    shown = ", ".join(names[:count])
    return shown + (f" and {len(names) - count} more" if len(names) > count else "")


def _some_files(folder: Path, count: int = 4, walk_at_most: int = 1000) -> str:
    """A few of the files under ``folder``, by their paths relative to it (a
    folder named alone says little when the file is deep inside it), counted
    without walking more than ``walk_at_most`` files of a large tree."""
    found: list[str] = []
    for top, dirs, files in os.walk(folder):
        dirs.sort()
        found += sorted((Path(top) / name).relative_to(folder).as_posix() for name in files)
        if len(found) > walk_at_most:
            return ", ".join(found[:count]) + f" and more than {walk_at_most - count} more"
    if not found:  # empty folders only
        return _few(f"{p.name}/" for p in folder.iterdir())
    return _few(found, count)


def _json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def output_kind(folder: Path) -> str | None:
    """The kind of pvnet-data output ``folder`` holds, by its marker (a file of
    ours by its content, not only its name); None for any other folder."""
    folder = Path(folder)
    manifest = _json(folder / _MANIFEST)
    if isinstance(manifest, dict) and manifest.get("format") == "pvnet-data/dataset":
        return DATASET
    settings = _json(folder / "settings.json")
    if isinstance(settings, dict) and {"train", "data", "val"} <= set(settings):
        return RUN
    marker = _json(folder / MARKER)
    if isinstance(marker, dict) and isinstance(marker.get("kind"), str) and isinstance(marker.get("files"), list):
        return marker["kind"]
    return None


def _files(folder: Path) -> set[str]:
    """Every file (and link) under ``folder``, relative to it, as POSIX paths."""
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if not p.is_dir() or p.is_symlink()}


def _child(name) -> bool:
    """Whether ``name`` names a folder's own entry (no path, no '..')."""
    return isinstance(name, str) and name not in ("", ".", "..") and "/" not in name and "\\" not in name


#: The names a data set's writer gives its files (store.shards.shard_name, assets' obj_%06d.ply, and
#: store.files.atomic_path's NAME.tmp-PID while one is written): nothing else in a data set is ours.
SHARD_FILE = re.compile(r"shard-(\d{5,})\.h5")
SHARD_TEMP = re.compile(r"shard-\d{5,}\.h5\.tmp-\d+")
_MODEL_FILE = re.compile(r"obj_\d{6,}\.ply(\.tmp-\d+)?")
_MANIFEST_TEMP = re.compile(r"dataset\.json\.tmp-\d+")


def _dataset_parts(folder: Path) -> set[str]:
    parts = (_json(folder / _MANIFEST) or {}).get("parts")
    return {p for p in parts if _child(p)} if isinstance(parts, dict) else set()


def _ours_in_dataset(parts: set[str], rel: str) -> bool:
    top, _, rest = rel.partition("/")
    if not rest:
        return rel in (_MANIFEST, _LOCK) or bool(_MANIFEST_TEMP.fullmatch(rel))
    if "/" in rest:
        return False
    if top == "models":
        return bool(_MODEL_FILE.fullmatch(rest))
    return top in parts and bool(SHARD_FILE.fullmatch(rest) or SHARD_TEMP.fullmatch(rest))


def _linked_folders(folder: Path) -> list[str]:
    """A data set's own folders that are links: never written through."""
    return sorted(n for n in ("models", *_dataset_parts(folder)) if (folder / n).is_symlink())


def foreign_files(folder: Path, kind: str) -> list[str]:
    """The files under ``folder`` (relative paths) that pvnet-data did not write
    as an output of ``kind``: what ``--overwrite`` must never delete."""
    folder = Path(folder)
    files = _files(folder)
    if kind == DATASET:
        parts = _dataset_parts(folder)
        return sorted(f for f in files if not _ours_in_dataset(parts, f))
    if kind == RUN:
        ours = {f for f in files if f in _RUN_FILES or ("/" not in f and fnmatch(f, "*.tmp-*"))}
        evaluation = folder / "eval"
        if output_kind(evaluation) == "evaluation":
            ours |= {f"eval/{f}" for f in _files(evaluation)} - {f"eval/{f}" for f in foreign_files(evaluation,
                                                                                                      "evaluation")}
        return sorted(files - ours)
    marker = _json(folder / MARKER) or {}
    recorded = {f for f in marker.get("files", []) if isinstance(f, str)}
    made = {d for d in marker.get("folders", []) if isinstance(d, str)}
    # A folder pvnet-data did not make there (the user's, even empty) is not ours either.
    return sorted((files - recorded - {MARKER}) | {f"{d}/" for d in _folders(folder) - made})


def _folders(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_dir() and not p.is_symlink()}


def write_marker(folder: Path, kind: str, **info) -> None:
    """Mark ``folder`` as an output of ``kind`` holding every file and folder in it now."""
    folder = Path(folder)
    files = sorted(_files(folder) - {MARKER})
    marker = {"kind": kind, **info, "files": files, "folders": sorted(_folders(folder))}
    (folder / MARKER).write_text(json.dumps(marker, indent=1) + "\n")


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
    if not {n for n in names if n != _LOCK and not (kind == DATASET and _MANIFEST_TEMP.fullmatch(n))}:
        return False  # empty, or a data set killed before its first manifest was written
    found = output_kind(out)
    if found == DATASET and _linked_folders(out):
        raise OutputError(out, f"{option} holds a data set whose {_few(_linked_folders(out))} is a link to "
                               "elsewhere; pvnet-data writes only into a data set's own folders: make it a "
                               f"folder, or choose another {option}")
    if found is None:
        raise OutputError(out, f"{option} exists and holds files pvnet-data did not write ({_some_files(out)}); "
                               f"refusing to write there{' even with --overwrite' if overwrite else ''}: choose "
                               f"a new or empty {option}")
    if found != kind:
        raise OutputError(out, f"{option} holds {_noun(found)} of pvnet-data, not {_noun(kind)}; refusing to "
                               "replace it"
                               f"{' even with --overwrite' if overwrite else ''}: choose another {option}")
    if overwrite:
        foreign = foreign_files(out, kind)
        if foreign:
            raise OutputError(out, f"--overwrite replaces only what pvnet-data wrote, and {option} also holds "
                                   f"{_few(foreign)}: move them away, or choose another {option} (nothing was "
                                   "written)")
    if not resumable and not overwrite:
        raise OutputError(out, f"{option} holds {_EARLIER.get(kind, 'an earlier ' + kind)}; pass --overwrite to "
                               f"replace it, or choose another {option}")
    return True


def remove_ours(out: str | Path, kind: str) -> None:
    """Delete what pvnet-data wrote in the data set folder ``out`` (``kind`` is
    :data:`DATASET`), file by file, nothing else; the folders it made go when
    they are left empty, the manifest last (until then the folder is ours)."""
    if kind != DATASET:
        raise ValueError(f"remove_ours deletes data sets' files only, not {kind}'s")
    out = Path(out)
    ours = sorted(set(_files(out)) - set(foreign_files(out, kind)) - {_MANIFEST, _LOCK})
    for rel in ours:
        (out / rel).unlink()
    for folder in sorted({rel.partition("/")[0] for rel in ours if "/" in rel}):
        try:
            (out / folder).rmdir()
        except OSError:  # not empty: something not ours stays, and so does its folder
            pass
    (out / _MANIFEST).unlink(missing_ok=True)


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


def _remove_stale_stages(out: Path) -> None:
    """Remove the staging folders (``.NAME.tmp-PID``, ``.NAME.old-PID``) that a
    killed command left beside ``out``: those of a process that is gone, and
    marked or still being written by us (never a folder of another name)."""
    stage = re.compile(rf"\.{re.escape(out.name)}\.(tmp|old)-(\d+)")
    for path in out.parent.iterdir() if out.parent.is_dir() else ():
        m = stage.fullmatch(path.name)
        if m and path.is_dir() and not path.is_symlink() and not pid_alive(int(m.group(2))):
            shutil.rmtree(path, ignore_errors=True)


@contextmanager
def staged_output(out: str | Path, overwrite: bool, inputs=(), kind: str = "export", **info) -> Iterator[Path]:
    """A fresh folder beside ``out`` to write an export (or another output of
    ``kind``) into, marked as ours (:func:`write_marker`,
    with ``info``) and renamed to ``out`` when the block ends without an error,
    removed when it raises, so that a refused or failed export leaves nothing
    behind. ``out`` is checked first (:func:`claim_output`):
    never an input nor inside one, never a file; an earlier output of ours is
    replaced only with ``overwrite``, anything else is refused."""
    out = Path(out).resolve()  # a link named as --out: the folder it points to is replaced, not the link
    claim_output(out, kind, inputs, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    _remove_stale_stages(out)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        yield tmp
        write_marker(tmp, kind, **info)
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            os.replace(out, old)
            late = foreign_files(old, kind) if output_kind(old) == kind else []
            if late:  # the user put files there while the new output was made: keep the old one whole
                os.replace(old, out)
                raise OutputError(out, f"--out gained files pvnet-data did not write while it ran ({_few(late)}); "
                                       "the earlier output is left as it was and the new one is dropped")
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
