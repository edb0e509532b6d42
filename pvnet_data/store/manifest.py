"""The manifest (``dataset.json``): what a data set holds, as typed objects,
read and written here and nowhere else.

A manifest names the data set, the digest that decides resumption
(``spec_hash``), its objects (model info in metres, with their model files),
its parts (each a list of shards with counts and checksums) and how it was
made (``provenance``: the spec, or the source of a truncated or imported set).
Only the main process of a job writes it, atomically.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from pvnet_data.errors import DatasetError
from pvnet_data.store.files import write_json_atomic

__all__ = ["MANIFEST", "MANIFEST_FORMAT", "MANIFEST_FORMAT_VERSION", "ShardRecord", "PartEntry", "Manifest",
           "read_manifest", "write_manifest"]

MANIFEST = "dataset.json"
MANIFEST_FORMAT = "pvnet-data/dataset"
MANIFEST_FORMAT_VERSION = 1
#: Provenance keys, in the order they are written.
PROVENANCE_KEYS = ("spec_file", "source", "truncation", "import", "spec", "assets")


@dataclass
class ShardRecord:
    """One finished shard: its file (relative to the data set), its place in
    the part and its checksum."""

    file: str
    shard_index: int
    first_index: int
    count: int
    sha256: str
    skipped: int | None = None  #: samples of its range that could not be made (parts with inexact counts)

    def to_json(self) -> dict:
        d = {"file": self.file, "shard_index": self.shard_index, "first_index": self.first_index,
             "count": self.count, "sha256": self.sha256}
        if self.skipped is not None:
            d["skipped"] = self.skipped
        return d

    @classmethod
    def from_json(cls, d: dict, where: str) -> "ShardRecord":
        try:
            return cls(str(d["file"]), int(d["shard_index"]), int(d["first_index"]), int(d["count"]),
                       str(d["sha256"]), None if d.get("skipped") is None else int(d["skipped"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: expected file, shard_index, first_index, count and sha256 ({exc})") from None


@dataclass
class PartEntry:
    """One part of a data set (``renders``, ``composites``, ``truncated``, a split)."""

    kind: str
    planned: int
    shard_size: int
    meta: dict = field(default_factory=dict)  #: what the part's plan adds (per_object, source, layout, ...)
    complete: bool = False
    shards: list[ShardRecord] = field(default_factory=list)
    count: int = 0
    skipped: int | None = None

    @property
    def num_shards(self) -> int:
        return -(-self.planned // self.shard_size)

    def to_json(self) -> dict:
        d = {"kind": self.kind, "planned": self.planned, "shard_size": self.shard_size, **self.meta,
             "complete": self.complete, "shards": [s.to_json() for s in self.shards], "count": self.count}
        if self.skipped is not None:
            d["skipped"] = self.skipped
        return d

    @classmethod
    def from_json(cls, d: dict, where: str) -> "PartEntry":
        known = {"kind", "planned", "shard_size", "complete", "shards", "count", "skipped"}
        try:
            shards = [ShardRecord.from_json(s, f"{where}.shards[{i}]") for i, s in enumerate(d.get("shards", []))]
            return cls(str(d["kind"]), int(d.get("planned", d.get("count", 0))), int(d["shard_size"]),
                       {k: v for k, v in d.items() if k not in known}, bool(d.get("complete", False)), shards,
                       int(d.get("count", 0)), None if d.get("skipped") is None else int(d["skipped"]))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"{where}: expected kind and shard_size ({exc})") from None


@dataclass
class Manifest:
    """A data set's manifest. ``objects`` are model-info dicts (metres, with
    ``model_file``); ``provenance`` holds ``spec`` (the resolved spec, or None),
    ``spec_file``, ``assets``, ``source``, ``truncation`` or ``import``."""

    name: str
    spec_hash: str
    pvnet_data_version: str
    objects: list[dict] = field(default_factory=list)
    parts: dict[str, PartEntry] = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)
    environment: dict = field(default_factory=dict)

    @property
    def spec(self) -> dict | None:
        return self.provenance.get("spec")

    @property
    def source(self) -> dict | None:
        return self.provenance.get("source")

    def to_json(self) -> dict:
        d = {"format": MANIFEST_FORMAT, "format_version": MANIFEST_FORMAT_VERSION, "name": self.name}
        d.update({k: self.provenance[k] for k in PROVENANCE_KEYS if k in self.provenance})
        d.update({k: v for k, v in self.provenance.items() if k not in PROVENANCE_KEYS})
        d.update({"spec_hash": self.spec_hash, "pvnet_data_version": self.pvnet_data_version,
                  "objects": self.objects, "parts": {k: v.to_json() for k, v in self.parts.items()},
                  "environment": self.environment})
        return d

    @classmethod
    def from_json(cls, d: dict, path: Path) -> "Manifest":
        if not isinstance(d, dict):
            raise DatasetError(path, "expected a JSON object")
        if d.get("format") != MANIFEST_FORMAT:
            raise DatasetError(path, f"format: expected {MANIFEST_FORMAT!r}, got {d.get('format')!r}")
        if d.get("format_version") != MANIFEST_FORMAT_VERSION:
            raise DatasetError(path, f"format_version: expected {MANIFEST_FORMAT_VERSION}, "
                                     f"got {d.get('format_version')!r}")
        for key in ("name", "spec_hash"):
            if not isinstance(d.get(key), str):
                raise DatasetError(path, f"{key}: expected a string, got {d.get(key)!r}")
        if not isinstance(d.get("parts", {}), dict) or not isinstance(d.get("objects", []), list):
            raise DatasetError(path, "parts: expected an object of parts, and objects: a list")
        try:
            parts = {name: PartEntry.from_json(e, f"parts.{name}") for name, e in d.get("parts", {}).items()}
        except ValueError as exc:
            raise DatasetError(path, str(exc)) from None
        fixed = {"format", "format_version", "name", "spec_hash", "pvnet_data_version", "objects", "parts",
                 "environment"}
        return cls(d["name"], d["spec_hash"], str(d.get("pvnet_data_version", "")), list(d.get("objects", [])),
                   parts, {k: v for k, v in d.items() if k not in fixed}, dict(d.get("environment", {})))


def read_manifest(root: str | Path) -> Manifest:
    """The manifest of the data set folder ``root``; a :class:`DatasetError` names
    the file and the field when it is missing or malformed."""
    path = Path(root) / MANIFEST
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DatasetError(root, f"no {MANIFEST} here: expected a pvnet-data data set folder "
                                 f"(made by `pvnet-data render`) or one of its parts") from None
    except json.JSONDecodeError as exc:
        raise DatasetError(path, f"not valid JSON (line {exc.lineno}: {exc.msg})") from None
    return Manifest.from_json(data, path)


def write_manifest(root: str | Path, manifest: Manifest) -> None:
    """Atomically replace the manifest of ``root``."""
    write_json_atomic(Path(root) / MANIFEST, manifest.to_json())
