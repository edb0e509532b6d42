"""Small facts about files that every writer shares: atomic replacement,
checksums, and digests of folders and data sets.

A file that exists under its final name is whole: writers write to a
temporary name beside it and rename it into place (``os.replace`` is atomic on
one file system), and remove the temporary file when anything fails.
"""

from __future__ import annotations

import hashlib
import json
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable, Iterator

__all__ = ["atomic_path", "user_cache_dir", "write_text_atomic", "write_json_atomic", "file_sha256", "listing_digest",
           "shards_digest"]


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; renamed to ``path`` when the
    block ends without an error, removed when it raises."""
    path = Path(path)
    tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def user_cache_dir(name: str) -> Path:
    """``$XDG_CACHE_HOME/pvnet-data/name`` (``~/.cache`` without it): where
    pvnet-data keeps what it can make again (Mesa's shaders, model info)."""
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "pvnet-data" / name


def write_text_atomic(path: str | Path, text: str) -> None:
    """Replace the file at ``path`` with ``text``, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path: str | Path, data, indent: int = 1, mkdir: bool = False) -> None:
    """Replace ``path`` with ``data`` as indented JSON and a final newline, atomically."""
    path = Path(path)
    if mkdir:
        path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(data, indent=indent) + "\n")


def file_sha256(path: str | Path) -> str:
    """The sha256 of a file's bytes, as hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def listing_digest(h, root: Path, files: Iterable[Path], end: str = "\n"):
    """Update the hash ``h`` with each file's path relative to ``root`` and its
    size (``rel:size`` then ``end``), which identifies a collection of files
    without reading them; returns ``h``."""
    for p in files:
        h.update(f"{Path(p).relative_to(root)}:{Path(p).stat().st_size}{end}".encode())
    return h


def shards_digest(h, manifest, parts: Iterable[str]):
    """Update the hash ``h`` with a data set's spec hash and the checksums of the
    shards of ``parts`` (of a :class:`~pvnet_data.store.manifest.Manifest`),
    which identify its samples exactly; returns ``h``."""
    h.update(manifest.spec_hash.encode())
    for part in parts:
        for shard in manifest.parts[part].shards:
            h.update(shard.sha256.encode())
    return h
