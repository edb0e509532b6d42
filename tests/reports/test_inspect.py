"""``pvnet-data inspect`` (pvnet_data.reports.inspect): its counts against the
shards read directly with h5py, and damaged shards named, not summed."""

from __future__ import annotations

import json
import re
import shutil

import h5py
import numpy as np
import pytest
import yaml

from pvnet_data import render_dataset
from pvnet_data.errors import DatasetError
from pvnet_data.spec import load_spec

from conftest import tiny_spec_dict


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Renders and composites made by the real job with the ray-cast renderer."""
    pytest.importorskip("embreex", reason="the ray-cast renderer needs embreex (the test extra)")
    from raycast import RaycastFactory

    tmp = tmp_path_factory.mktemp("inspect")
    spec_file = tmp / "spec.yaml"
    spec_file.write_text(yaml.safe_dump(tiny_spec_dict(tmp / "ds", **{"renders.count": 9,
                                                                      "composites": {"count": 5}})))
    return render_dataset(load_spec(spec_file), RaycastFactory(), workers=1, progress=False)


def _direct(root, part):
    """(samples, shards, instances per obj_id, visib_fract) of a part, read with h5py."""
    shards = sorted((root / part).glob("*.h5"))
    count, per_obj, visib = 0, {}, []
    for path in shards:
        with h5py.File(path, "r") as f:
            count += len(f["kind"])
            for oid in f["instances/obj_id"][()]:
                per_obj[int(oid)] = per_obj.get(int(oid), 0) + 1
            visib.extend(f["instances/visib_fract"][()].tolist())
    return count, len(shards), per_obj, np.asarray(visib)


def test_counts_are_the_shards_own(dataset):
    from pvnet_data.reports.inspect import inspect_dataset

    text = inspect_dataset(dataset)
    manifest = json.loads((dataset / "dataset.json").read_text())
    assert f"spec hash {manifest['spec_hash']}" in text
    for part in ("renders", "composites"):
        count, shards, per_obj, visib = _direct(dataset, part)
        line = next(ln for ln in text.splitlines() if ln.startswith(f"part {part}:"))
        assert f"{count} sample{'s' if count != 1 else ''} in {shards} shard{'s' if shards != 1 else ''} of 4" in line
        block = text.split(f"part {part}:", 1)[1]
        assert ", ".join(f"{k}: {v}" for k, v in sorted(per_obj.items())) in block
        got = re.search(r"visib_fract min ([\d.]+) median ([\d.]+) max ([\d.]+)", block).groups()
        assert [float(g) for g in got] == pytest.approx([visib.min(), np.median(visib), visib.max()], abs=5e-4)
    assert text.splitlines()[-1] == "verify     every shard matches its checksum"


def test_a_damaged_shard_is_named_and_quick_skips_the_checksums(dataset, tmp_path):
    from pvnet_data.reports.inspect import inspect_dataset, summarize

    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    assert summarize(copy, verify=False)[0].splitlines()[-1].startswith("verify     skipped (--quick)")
    victim = sorted((copy / "renders").glob("*.h5"))[1]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte: the checksum differs, the file may still open
    victim.write_bytes(bytes(data))
    report, problems = summarize(copy)
    assert problems and all(victim.name in p for p in problems)
    with pytest.raises(DatasetError, match=re.escape(victim.name)):
        inspect_dataset(copy)
