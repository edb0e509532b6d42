"""Small facts about files (pvnet_data.store.files): a file under its final name
is whole (atomic replacement, nothing left behind on failure), checksums are
sha256 of the bytes (hashlib on the whole file, here), and the digests of a
folder listing and of a data set's shards follow their documented strings."""

from __future__ import annotations

import hashlib
import json

import pytest

from pvnet_data.store.files import (atomic_path, file_sha256, listing_digest, shards_digest, user_cache_dir,
                                    write_json_atomic, write_text_atomic)
from pvnet_data.store.manifest import Manifest, PartEntry, ShardRecord


def test_atomic_path_renames_into_place_when_the_block_ends(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp != target
        tmp.write_text("new")
        assert target.read_text() == "old"  # the final name holds the old file until the end
    assert target.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_path_leaves_the_old_file_and_no_temporary_on_failure(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(OSError, match="disk full"):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise OSError("disk full")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_text_and_json_are_written_whole(tmp_path):
    write_text_atomic(tmp_path / "t.txt", "hello\n")
    assert (tmp_path / "t.txt").read_text() == "hello\n"
    write_json_atomic(tmp_path / "sub" / "d.json", {"b": [1, 2], "a": None}, mkdir=True)
    text = (tmp_path / "sub" / "d.json").read_text()
    assert text == json.dumps({"b": [1, 2], "a": None}, indent=1) + "\n"
    with pytest.raises(FileNotFoundError):
        write_json_atomic(tmp_path / "none" / "d.json", {})  # no folder made unless asked


def test_file_sha256_is_the_sha256_of_the_bytes(tmp_path):
    data = bytes(range(256)) * 9000  # 2.3 MB: two whole read blocks of 1 MiB and a partial one
    (tmp_path / "f").write_bytes(data)
    assert file_sha256(tmp_path / "f") == hashlib.sha256(data).hexdigest()
    (tmp_path / "e").write_bytes(b"")
    assert file_sha256(tmp_path / "e") == hashlib.sha256(b"").hexdigest()


def test_listing_digest_is_relative_paths_and_sizes(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "x.png").write_bytes(b"12345")
    (tmp_path / "y.jpg").write_bytes(b"")
    files = [tmp_path / "d" / "x.png", tmp_path / "y.jpg"]
    expected = hashlib.sha256(b"d/x.png:5\ny.jpg:0\n").hexdigest()
    assert listing_digest(hashlib.sha256(), tmp_path, files).hexdigest() == expected
    assert listing_digest(hashlib.sha256(), tmp_path, files, end="|").hexdigest() == \
        hashlib.sha256(b"d/x.png:5|y.jpg:0|").hexdigest()


def test_shards_digest_is_the_spec_hash_then_the_parts_checksums_in_order():
    def part(*sums):
        return PartEntry("p", len(sums), 1, shards=[ShardRecord(f"s{i}", i, i, 1, s) for i, s in enumerate(sums)])

    m = Manifest("x", "H", "0", parts={"renders": part("r0", "r1"), "composites": part("c0")})
    assert shards_digest(hashlib.sha256(), m, ["renders", "composites"]).hexdigest() == \
        hashlib.sha256(b"Hr0r1c0").hexdigest()
    assert shards_digest(hashlib.sha256(), m, ["composites"]).hexdigest() == hashlib.sha256(b"Hc0").hexdigest()


def test_the_users_cache_is_under_xdg_cache_home(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert user_cache_dir("models") == tmp_path / "pvnet-data" / "models"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert user_cache_dir("mesa") == tmp_path / "home" / ".cache" / "pvnet-data" / "mesa"
