"""The manifest, dataset.json (pvnet_data.store.manifest): written as the
format says (docs/format.md: its keys in order, read back as JSON here, not
through the reader), read back the same, and each malformed file refused
naming the file and the field."""

from __future__ import annotations

import json

import pytest

from pvnet_data.errors import DatasetError
from pvnet_data.store.manifest import (MANIFEST, MANIFEST_FORMAT, MANIFEST_FORMAT_VERSION, Manifest, PartEntry,
                                       ShardRecord, read_manifest, write_manifest)


def _manifest() -> Manifest:
    shards = [ShardRecord("renders/shard-000000.h5", 0, 0, 4, "a" * 64),
              ShardRecord("renders/shard-000001.h5", 1, 4, 2, "b" * 64, skipped=1)]
    return Manifest(name="tiny", spec_hash="f" * 64, pvnet_data_version="0.1.0",
                    objects=[{"obj_id": 1, "diameter": 0.1, "model_file": "models/obj_000001.ply"}],
                    parts={"renders": PartEntry("renders", planned=7, shard_size=4, meta={"per_object": False},
                                                complete=True, shards=shards, count=6, skipped=1)},
                    provenance={"spec": {"name": "tiny"}, "spec_file": "tiny.yaml", "later_key": 3},
                    environment={"python": "3.12"})


def test_written_as_the_format_says_and_read_back_the_same(tmp_path):
    m = _manifest()
    write_manifest(tmp_path, m)
    raw = json.loads((tmp_path / MANIFEST).read_text())
    assert list(raw) == ["format", "format_version", "name", "spec_file", "spec", "later_key", "spec_hash",
                         "pvnet_data_version", "objects", "parts", "environment"]
    assert raw["format"] == "pvnet-data/dataset" == MANIFEST_FORMAT and raw["format_version"] == 1
    assert raw["parts"]["renders"] == {
        "kind": "renders", "planned": 7, "shard_size": 4, "per_object": False, "complete": True,
        "shards": [{"file": "renders/shard-000000.h5", "shard_index": 0, "first_index": 0, "count": 4,
                    "sha256": "a" * 64},
                   {"file": "renders/shard-000001.h5", "shard_index": 1, "first_index": 4, "count": 2,
                    "sha256": "b" * 64, "skipped": 1}],
        "count": 6, "skipped": 1}
    back = read_manifest(tmp_path)
    assert back == m
    assert back.spec == {"name": "tiny"} and back.source is None
    assert back.parts["renders"].num_shards == 2  # ceil(7 / 4)


@pytest.mark.parametrize("planned, size, shards", [(0, 4, 0), (1, 4, 1), (8, 4, 2), (9, 4, 3), (5, 1, 5)])
def test_a_part_has_as_many_shards_as_its_plan_fills(planned, size, shards):
    assert PartEntry("renders", planned, size).num_shards == shards


def test_a_part_without_planned_plans_its_count(tmp_path):
    """Older manifests wrote no ``planned``: the count is the plan."""
    part = PartEntry.from_json({"kind": "truncated", "shard_size": 4, "count": 5, "complete": True}, "parts.t")
    assert (part.planned, part.count, part.num_shards, part.meta) == (5, 5, 2, {})


def _broken(tmp_path, change) -> str:
    raw = _manifest().to_json()
    change(raw)
    (tmp_path / MANIFEST).write_text(json.dumps(raw))
    with pytest.raises(DatasetError) as e:
        read_manifest(tmp_path)
    return str(e.value)


@pytest.mark.parametrize("change, words", [
    (lambda d: d.update(format="other/thing"), "format: expected 'pvnet-data/dataset', got 'other/thing'"),
    (lambda d: d.update(format_version=MANIFEST_FORMAT_VERSION + 1), "format_version: expected 1, got 2"),
    (lambda d: d.update(name=3), "name: expected a string, got 3"),
    (lambda d: d.pop("spec_hash"), "spec_hash: expected a string, got None"),
    (lambda d: d.update(parts=[]), "parts: expected an object of parts"),
    (lambda d: d["parts"]["renders"].pop("kind"), "parts.renders: expected kind and shard_size"),
    (lambda d: d["parts"]["renders"]["shards"][1].pop("sha256"),
     "parts.renders.shards[1]: expected file, shard_index, first_index, count and sha256"),
    (lambda d: d["parts"]["renders"]["shards"][0].update(count="four"), "parts.renders.shards[0]: expected file"),
])
def test_a_malformed_manifest_is_named_with_its_field(tmp_path, change, words):
    msg = _broken(tmp_path, change)
    assert str(tmp_path / MANIFEST) in msg and words in msg, msg


def test_no_manifest_and_not_json_are_named(tmp_path):
    with pytest.raises(DatasetError, match=f"no {MANIFEST} here: expected a pvnet-data data set folder"):
        read_manifest(tmp_path)
    (tmp_path / MANIFEST).write_text('{"format": \n')
    with pytest.raises(DatasetError, match=r"dataset.json: not valid JSON \(line 2: "):
        read_manifest(tmp_path)
    (tmp_path / MANIFEST).write_text("[1, 2]")
    with pytest.raises(DatasetError, match="expected a JSON object"):
        read_manifest(tmp_path)
