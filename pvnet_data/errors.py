"""Errors that are the user's to fix: each names the file, the field and what was expected.

The CLI prints them as one line without a traceback; everything else is a bug.
"""

from __future__ import annotations

from pathlib import Path


class PvnetDataError(Exception):
    """Base class of the errors a user can act on."""


class SpecError(PvnetDataError):
    """A dataset spec file is malformed: ``FILE: FIELD: expected ...``."""

    def __init__(self, file: str | Path | None, field: str, message: str):
        self.file, self.field, self.message = file, field, message
        where = f"{file}: " if file is not None else ""
        super().__init__(f"{where}{field}: {message}" if field else f"{where}{message}")


class ModelError(PvnetDataError):
    """An object model cannot be used: ``FILE: ...``."""

    def __init__(self, file: str | Path, message: str):
        self.file = file
        super().__init__(f"{file}: {message}")


class DatasetError(PvnetDataError):
    """A data set on disk is missing, incomplete or damaged: ``PATH: ...``."""

    def __init__(self, path: str | Path, message: str):
        self.path = path
        super().__init__(f"{path}: {message}")


class MissingDependencyError(PvnetDataError):
    """An optional dependency is not installed; the message names the extra."""
