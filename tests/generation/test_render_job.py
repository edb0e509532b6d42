"""The render job (pvnet_data.generation.render_job): shards and manifest,
the same samples whatever the workers and shard size, resumption after an
interruption, damaged and missing shards made again, another spec refused.
(Reading the data set back is tests/store/test_dataset.py's.)"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from pvnet_data import open_dataset
from pvnet_data.errors import DatasetError, OutputError
from pvnet_data import render_dataset
from pvnet_data.store.files import file_sha256
from pvnet_data.spec import load_spec
from pvnet_data.renderers import RendererFactory, create_renderer

FACTORY = RendererFactory("osmesa", 1)

pytestmark = pytest.mark.gl


def shard_hashes(root):
    return {p.name: file_sha256(p) for p in sorted((root / "renders").glob("shard-*.h5"))}


@pytest.fixture(scope="module")
def reference(make_dataset):
    """A tiny data set made by one in-process worker: 10 renders in shards of 4."""
    root = make_dataset("ref")
    return root.parent / "spec.yaml", root


def test_layout_and_manifest(reference):
    _, root = reference
    assert sorted(p.name for p in (root / "renders").iterdir()) == [
        "shard-00000.h5", "shard-00001.h5", "shard-00002.h5"]
    m = json.loads((root / "dataset.json").read_text())
    part = m["parts"]["renders"]
    assert part["complete"] and part["count"] == part["planned"] == 10 and [s["count"] for s in part["shards"]] == [4, 4, 2]
    for s in part["shards"]:
        assert file_sha256(root / s["file"]) == s["sha256"]
    assert m["spec"]["seed"] == 7 and len(m["spec_hash"]) == 16 and m["pvnet_data_version"]
    obj = m["objects"][0]
    assert obj["obj_id"] == 1 and len(obj["keypoints_3d"]) == 9 and (root / obj["model_file"]).is_file()


def test_same_samples_whatever_the_worker_count(reference, tmp_path):
    spec_path, root = reference
    spec = load_spec(spec_path, [f"output.dir={tmp_path / 'two'}"])
    two = render_dataset(spec, FACTORY, workers=2, progress=False)
    assert shard_hashes(two) == shard_hashes(root)  # byte-identical shards


def test_shard_size_does_not_change_the_samples(reference, tmp_path):
    spec_path, root = reference
    spec = load_spec(spec_path, [f"output.dir={tmp_path / 'big'}", "output.shard_size=10"])
    big = open_dataset(render_dataset(spec, FACTORY, workers=1, progress=False))
    ref = open_dataset(root)
    for i in (0, 5, 9):
        np.testing.assert_array_equal(big[i]["rgb"], ref[i]["rgb"])
        np.testing.assert_array_equal(big[i]["instances"][0]["R"], ref[i]["instances"][0]["R"])


@dataclass(frozen=True)
class FailingFactory:
    """A renderer that dies on its n-th render, like a killed worker."""

    fail_at: int

    def __call__(self):
        inner = create_renderer("osmesa", 1)
        calls = {"n": 0}

        class Dying:
            def add_object(self, *a):
                inner.add_object(*a)

            def render(self, *a, **k):
                calls["n"] += 1
                if calls["n"] == self_fail_at:
                    raise KeyboardInterrupt
                return inner.render(*a, **k)

            def close(self):
                inner.close()

        self_fail_at = self.fail_at
        return Dying()


def test_interrupted_run_resumes_to_the_same_result(reference, tmp_path):
    spec_path, root = reference
    spec = load_spec(spec_path, [f"output.dir={tmp_path / 'resume'}"])
    with pytest.raises(DatasetError, match="interrupted; 1 of 3 shards"):
        render_dataset(spec, FailingFactory(fail_at=7), workers=1, progress=False)
    out = tmp_path / "resume"
    m = json.loads((out / "dataset.json").read_text())
    assert not m["parts"]["renders"]["complete"] and len(m["parts"]["renders"]["shards"]) == 1
    assert not list((out / "renders").glob("*.tmp-*"))  # no half shard left
    with pytest.raises(DatasetError, match="incomplete"):
        open_dataset(out)
    before = file_sha256(out / "renders" / "shard-00000.h5")
    mtime = (out / "renders" / "shard-00000.h5").stat().st_mtime_ns
    render_dataset(spec, FACTORY, workers=2, progress=False)
    assert shard_hashes(out) == shard_hashes(root)
    assert (out / "renders" / "shard-00000.h5").stat().st_mtime_ns == mtime  # kept, not remade
    assert file_sha256(out / "renders" / "shard-00000.h5") == before
    assert len(open_dataset(out)) == 10


def test_damaged_and_missing_shards_are_remade(reference, tmp_path):
    spec_path, root = reference
    spec = load_spec(spec_path, [f"output.dir={tmp_path / 'fix'}"])
    out = render_dataset(spec, FACTORY, workers=1, progress=False)
    (out / "renders" / "shard-00001.h5").unlink()
    with open(out / "renders" / "shard-00002.h5", "r+b") as f:
        f.seek(2000)
        f.write(b"garbage")
    (out / "renders" / "shard-00000.h5.tmp-999").write_bytes(b"half")
    render_dataset(spec, FACTORY, workers=1, progress=False)
    assert shard_hashes(out) == shard_hashes(root)
    assert not list((out / "renders").glob("*.tmp-*"))


def test_another_spec_in_the_same_folder_is_refused(reference, tmp_path):
    spec_path, _ = reference
    spec = load_spec(spec_path, [f"output.dir={tmp_path / 'o'}", "renders.count=2"])
    render_dataset(spec, FACTORY, workers=1, progress=False)
    other = load_spec(spec_path, [f"output.dir={tmp_path / 'o'}", "renders.count=2", "seed=99"])
    with pytest.raises(DatasetError, match="made from other inputs or settings"):
        render_dataset(other, FACTORY, workers=1, progress=False)
    render_dataset(other, FACTORY, workers=1, progress=False, overwrite=True)
    assert json.loads((tmp_path / "o" / "dataset.json").read_text())["spec"]["seed"] == 99
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine")
    foreign = load_spec(spec_path, [f"output.dir={tmp_path / 'foreign'}"])
    with pytest.raises(OutputError, match=r"holds files pvnet-data did not write \(notes\.txt\)"):
        render_dataset(foreign, FACTORY, workers=1, progress=False)
