"""The job engine (plan, verify, resume, record, lock, executors) on a part
with no renderer (tests/fake_part.py), so that these run on a bare install."""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import numpy as np
import pytest

from pvnet_data import open_dataset
from pvnet_data.errors import DatasetError, WorkerError
from pvnet_data.generation.jobs import RunOptions, run_job
from pvnet_data.store.lock import LOCK_FILE
from pvnet_data.store.manifest import read_manifest

from fake_part import FakeSettings, box_mesh, fake_context, fake_job


def _run(settings, root, workers=1, **options):
    warm = (("renders", fake_context),)
    return run_job(settings, warm, lambda: fake_job(settings, root), None,
                   RunOptions(workers=workers, progress=False, **options))


def _shards(root) -> dict:
    return {s.file: s.sha256 for part in read_manifest(root).parts.values() for s in part.shards}


@pytest.fixture(scope="module")
def mesh(tmp_path_factory):
    return box_mesh(tmp_path_factory.mktemp("mesh"))


@pytest.fixture(scope="module")
def reference(mesh, tmp_path_factory):
    root = tmp_path_factory.mktemp("ref") / "ds"
    _run(FakeSettings(mesh), root)
    return root


def test_the_same_shards_whatever_the_workers(mesh, reference, tmp_path):
    two = _run(FakeSettings(mesh), tmp_path / "two", workers=2)
    assert _shards(two) == _shards(reference) and len(_shards(two)) == 3
    part = read_manifest(two).parts["renders"]
    assert part.complete and part.count == 10


def test_what_the_part_made_is_what_a_reader_reads(mesh, reference):
    """The samples come back as the part made them: mask and depth at their
    boxes, the instance's fields and flags, params."""
    from fake_part import FakeContext

    made = FakeContext(FakeSettings(mesh), None).make_sample(5)
    ds = open_dataset(reference)
    got = ds.read_placed(5)
    assert np.array_equal(got["rgb"], made.rgb) and got["params"] == made.params
    for key in ("mask", "depth"):
        assert (got[key].x, got[key].y) == (getattr(made, key).x, getattr(made, key).y)
        assert np.array_equal(got[key].crop, getattr(made, key).crop)
    (inst,) = got["instances"]
    want = made.instances[0].as_dict()
    for name, value in want.items():
        np.testing.assert_array_equal(inst[name], value, err_msg=name)


def test_an_error_in_the_part_names_the_sample_and_the_rerun_completes(mesh, reference, tmp_path):
    root = tmp_path / "ds"
    for workers in (1, 2):
        with pytest.raises(WorkerError, match=r"renders/000006.*the fake part fails here"):
            _run(FakeSettings(mesh, crash_at=6), root, workers=workers)
    kept = _shards(root)
    assert "renders/shard-00000.h5" in kept and "renders/shard-00001.h5" not in kept
    assert not read_manifest(root).parts["renders"].complete
    _run(FakeSettings(mesh), root)  # the same job (same digest): resumed, the rest made
    assert _shards(root) == _shards(reference)


def test_a_killed_worker_is_replaced_and_its_shard_made_again(mesh, reference, tmp_path):
    marker = tmp_path / "died"
    root = _run(FakeSettings(mesh, die_at=5, died_marker=str(marker)), tmp_path / "ds", workers=2)
    assert marker.exists()  # it did die once
    assert _shards(root) == _shards(reference)


def test_damaged_and_missing_shards_are_made_again(mesh, reference, tmp_path):
    root = tmp_path / "ds"
    _run(FakeSettings(mesh), root)
    data = bytearray((root / "renders/shard-00001.h5").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (root / "renders/shard-00001.h5").write_bytes(bytes(data))
    (root / "renders/shard-00002.h5").unlink()
    (root / "renders/shard-00000.h5.tmp-123").write_bytes(b"half")  # a killed writer's temporary shard
    _run(FakeSettings(mesh), root)
    assert _shards(root) == _shards(reference)
    assert sorted(p.name for p in (root / "renders").iterdir()) == [f"shard-0000{k}.h5" for k in range(3)]


def test_other_settings_are_refused_or_replaced_with_overwrite(mesh, reference, tmp_path):
    root = tmp_path / "ds"
    _run(FakeSettings(mesh), root)
    with pytest.raises(DatasetError, match="made from other inputs or settings"):
        _run(FakeSettings(mesh, seed=4), root)
    assert _shards(root) == _shards(reference)
    _run(FakeSettings(mesh, seed=4), root, overwrite=True)
    assert _shards(root) != _shards(reference) and read_manifest(root).parts["renders"].complete


def test_one_writer_per_data_set(mesh, tmp_path):
    root = tmp_path / "ds"
    root.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (root / LOCK_FILE).write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname(),
                                                  "started": "2026-12-18 10:00:00"}))
        with pytest.raises(DatasetError, match=f"another pvnet-data \\(pid {holder.pid}"):
            _run(FakeSettings(mesh), root)
    finally:
        holder.kill()
        holder.wait()
    _run(FakeSettings(mesh), root)  # the holder is gone: its stale lock is taken over
    assert not (root / LOCK_FILE).exists() and read_manifest(root).parts["renders"].complete


def test_a_run_that_fails_before_its_first_shard_leaves_nothing(mesh, reference, tmp_path):
    """An error in the first sample (the user's to fix: a spec that cannot be
    made) leaves no folder behind, so the corrected run, of any spec, goes
    there without --overwrite; into a folder that existed, it leaves the
    folder as it was (empty)."""
    root = tmp_path / "new"
    for workers in (1, 2):
        with pytest.raises(WorkerError, match="the fake part fails here"):
            _run(FakeSettings(mesh, crash_at=0), root, workers=workers)
        assert not root.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    with pytest.raises(WorkerError):
        _run(FakeSettings(mesh, crash_at=0), kept)
    assert kept.is_dir() and list(kept.iterdir()) == []
    _run(FakeSettings(mesh, seed=4), root)  # another spec: made there as in a new folder
    assert read_manifest(root).parts["renders"].complete


def test_what_a_killed_run_left_before_its_first_shard_is_taken_over(mesh, reference, tmp_path):
    """A run killed before its first shard (no chance to clean up) leaves a
    manifest and models but no sample: the next run, of another spec, takes
    the folder over without --overwrite; one with a shard is still refused."""
    import shutil

    root = tmp_path / "ds"
    _run(FakeSettings(mesh, seed=4), root)
    shutil.rmtree(root / "renders")  # as if killed before its first shard: manifest and models only
    manifest = json.loads((root / "dataset.json").read_text())
    for part in manifest["parts"].values():
        part["shards"], part["count"], part["complete"] = [], 0, False
    (root / "dataset.json").write_text(json.dumps(manifest))
    (root / "renders").mkdir()
    _run(FakeSettings(mesh), root)
    assert _shards(root) == _shards(reference)
    with pytest.raises(DatasetError, match="made from other inputs or settings"):
        _run(FakeSettings(mesh, seed=4), root)  # it holds samples now: refused as before


def test_inspect_counts_in_words(mesh, tmp_path):
    from pvnet_data.reports.inspect import inspect_dataset

    root = _run(FakeSettings(mesh, total=1, shard_size=4), tmp_path / "one")
    assert "1 sample in 1 shard of 4" in inspect_dataset(root)
    root = _run(FakeSettings(mesh, total=5, shard_size=4), tmp_path / "five")
    assert "5 samples in 2 shards of 4" in inspect_dataset(root)


def test_a_part_with_most_samples_skipped_is_not_called_complete(mesh, tmp_path):
    """Parts that may skip samples (scene views without a view) say how many
    were skipped and, past the part's limit, stop without marking it complete."""
    root = tmp_path / "most"
    with pytest.raises(DatasetError, match=r"renders: 6 of 10 planned samples were skipped .* so the part is not "
                                           r"marked complete; check the fake part"):
        _run(FakeSettings(mesh, skip_below=6), root)
    part = read_manifest(root).parts["renders"]
    assert not part.complete and part.skipped == 6 and part.count == 4  # the shards are kept
    few = _run(FakeSettings(mesh, skip_below=3), tmp_path / "few")
    part = read_manifest(few).parts["renders"]
    assert part.complete and part.skipped == 3 and part.count == 7
