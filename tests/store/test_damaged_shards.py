"""Nothing silent: a damaged shard is never read quietly.

Every reader of a data set compares each shard with its checksum in the manifest
before its first read (pvnet_data.store.shards.ShardReader); ``inspect`` exits
non-zero on a damaged or unreadable shard. The data sets are made by the real
render job with the ray-cast renderer, so no OpenGL is needed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pvnet_data import open_dataset, render_dataset
from pvnet_data.errors import DatasetError
from pvnet_data.spec import load_spec

from conftest import tiny_spec_dict

PVNET_DATA = str(Path(sys.executable).parent / "pvnet-data")


def _flip(path: Path, start: int, count: int) -> None:
    data = bytearray(path.read_bytes())
    for i in range(start, start + count):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.fixture
def damaged(tmp_path):
    """A data set of 3 render shards: shard 1 with 2,000 bytes flipped in its
    middle, shard 2 with its HDF5 header flipped; shard 0 whole."""
    pytest.importorskip("embreex", reason="the ray-cast renderer needs embreex (the test extra)")
    from raycast import RaycastFactory

    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "ds", **{"renders.count": 12})))
    root = render_dataset(load_spec(spec_file), RaycastFactory(), workers=1, progress=False)
    middle = root / "renders" / "shard-00001.h5"
    _flip(middle, middle.stat().st_size // 2, 2000)
    _flip(root / "renders" / "shard-00002.h5", 0, 64)
    return spec_file, root


def test_every_read_checks_the_shard(damaged):
    _, root = damaged
    ds = open_dataset(root)
    assert ds[0]["rgb"].shape == (120, 160, 3)  # shard 0 is whole and reads
    for i in (4, 8):  # a sample of each damaged shard
        with pytest.raises(DatasetError, match=r"shard-0000[12]\.h5: this shard is damaged: its sha256 is .*the "
                                               r"manifest records .*rerun the command"):
            ds[i]
    with pytest.raises(DatasetError, match=r"shard-00001\.h5: this shard is damaged"):
        ds.instance_table()  # the annotations are checked too, not only the pixels
    # Without the check (readers of tables alone may skip it) the flipped header is still named.
    quick = open_dataset(root, verify=False)
    with pytest.raises(DatasetError, match=r"shard-00002\.h5: cannot open this shard"):
        quick[8]


def test_exports_refuse_damaged_data_and_write_nothing(damaged, tmp_path):
    from pvnet_data import export_clean_pvnet

    _, root = damaged
    with pytest.raises(DatasetError, match=r"shard-00001\.h5: this shard is damaged"):
        export_clean_pvnet(root, tmp_path / "export", progress=False)
    assert not (tmp_path / "export").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".export")]


def test_inspect_exits_non_zero_naming_each_damaged_shard(damaged):
    _, root = damaged
    full = subprocess.run([PVNET_DATA, "inspect", str(root)], capture_output=True, text=True)
    assert full.returncode == 2, full.stdout + full.stderr
    for k in (1, 2):  # the checksum finds the flipped middle as well as the flipped header
        assert f"shard-0000{k}.h5: this shard is damaged" in full.stderr
    assert "DAMAGED: 2 of 3 shards cannot be read" in full.stdout
    assert "Corrupt JPEG" not in full.stderr and "WARN" not in full.stderr
    quick = subprocess.run([PVNET_DATA, "inspect", "--quick", str(root)], capture_output=True, text=True)
    assert quick.returncode == 2 and "shard-00002.h5: cannot open this shard" in quick.stderr, quick.stderr
    assert ", complete" not in quick.stdout.split("part renders")[1].split("\n")[0]


def test_render_makes_damaged_shards_again(damaged):
    from raycast import RaycastFactory

    spec_file, root = damaged
    render_dataset(load_spec(spec_file), RaycastFactory(), workers=1, progress=False)
    run = subprocess.run([PVNET_DATA, "inspect", str(root)], capture_output=True, text=True)
    assert run.returncode == 0 and "every shard matches its checksum" in run.stdout, run.stderr
    assert len(open_dataset(root)) == 12


def test_inspect_into_a_closed_pipe_says_nothing_more(damaged):
    _, root = damaged
    for _ in range(3):  # the reader is gone before the report's first write: the write fails with EPIPE
        run = subprocess.run(["bash", "-c", f"'{PVNET_DATA}' inspect --quick '{root}' | true"],
                             capture_output=True, text=True)
        assert "Traceback" not in run.stderr and "BrokenPipe" not in run.stderr, run.stderr
