"""Errors that are the user's to fix: each names the file, the field and what was expected.

The CLI prints them as one line without a traceback; everything else is a bug.
Every class survives pickling (``__reduce__`` gives its own arguments back), so
an error raised in a worker process reaches the user exactly as it does in one
process.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["PvnetDataError", "SpecError", "ModelError", "DatasetError", "OutputError", "MissingDependencyError",
           "WorkerError", "validation_field", "validation_message"]


class PvnetDataError(Exception):
    """Base class of the errors a user can act on."""


class SpecError(PvnetDataError):
    """A dataset spec file is malformed: ``FILE: FIELD: expected ...``."""

    def __init__(self, file: str | Path | None, field: str, message: str):
        self.file, self.field, self.message = file, field, message
        where = f"{file}: " if file is not None else ""
        super().__init__(f"{where}{field}: {message}" if field else f"{where}{message}")

    def __reduce__(self):
        return type(self), (self.file, self.field, self.message)


class _AtPath(PvnetDataError):
    """An error about one file or folder: ``PATH: message``."""

    def __init__(self, path: str | Path, message: str):
        self.path, self.message = path, message
        super().__init__(f"{path}: {message}")

    def __reduce__(self):
        return type(self), (self.path, self.message)


class ModelError(_AtPath):
    """An object model cannot be used: ``FILE: ...``."""

    @property
    def file(self) -> str | Path:
        return self.path


class DatasetError(_AtPath):
    """A data set on disk is missing, incomplete or damaged: ``PATH: ...``."""


class OutputError(_AtPath):
    """A command may not write where it was asked to: the path is an input, a
    file, or holds what pvnet-data did not write (``pvnet_data.store.outputs``)."""


class MissingDependencyError(PvnetDataError):
    """An optional dependency is not installed; the message names the extra."""


class WorkerError(PvnetDataError):
    """A sample could not be made in a worker, for a reason that is not one of the
    errors above (a crash in a renderer, a bug): ``WHERE: sample ID: what``, with
    the worker's traceback kept in ``traceback``."""

    def __init__(self, where: str, sample: str, message: str, traceback: str = ""):
        self.where, self.sample, self.message, self.traceback = where, sample, message, traceback
        super().__init__(f"{where}: sample {sample}: {message}")

    def __reduce__(self):
        return type(self), (self.where, self.sample, self.message, self.traceback)


def validation_field(loc: tuple) -> str:
    """The field path of a pydantic validation error's ``loc``, as a spec writes it (``objects[0].mesh``)."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("function-after", "tuple", "constrained-str"):
            continue
        else:
            out += ("." if out else "") + str(part)
    return out


def validation_message(err: dict) -> str:
    """A pydantic validation error in the words of our errors: what was expected, and what was given."""
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    kind = err["type"]
    if kind == "extra_forbidden":
        return "unknown key (check its spelling; docs/spec.md lists the fields)"
    if kind == "missing":
        return "missing required field"
    got = err.get("input")
    if kind not in ("value_error",) and got is not None and not isinstance(got, (dict, list)):
        msg += f", got {got!r}"
    return msg[0].lower() + msg[1:] if msg and not msg.startswith("expected") else msg
