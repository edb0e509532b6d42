"""The HDF5 shards (pvnet_data.store.shards): images encoded in the channel
order they are given, a shard's attributes and bytes as written (read back
with h5py and hashlib, not the reader), older and newer format versions, and
nothing silent: a damaged shard is never read quietly.

Every reader of a data set compares each shard with its checksum in the manifest
before its first read (pvnet_data.store.shards.ShardReader); ``inspect`` exits
non-zero on a damaged or unreadable shard. The data sets are made by the real
render job with the ray-cast renderer, so no OpenGL is needed."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import yaml

from pvnet_data import open_dataset, render_dataset
from pvnet_data.errors import DatasetError
from pvnet_data.spec import load_spec
from pvnet_data.store.shards import (SHARD_FORMAT, SHARD_FORMAT_VERSION, ShardReader, decode_image, encode_image,
                                     keypoint_rows, read_shard_attrs, shard_name, write_shard)

from conftest import tiny_spec_dict

PVNET_DATA = str(Path(sys.executable).parent / "pvnet-data")


def test_shard_names_and_keypoint_rows():
    assert shard_name(0) == "shard-00000.h5" and shard_name(123) == "shard-00123.h5"
    assert keypoint_rows({"num_keypoints": np.int64(9)}) == 9  # K + 1 rows, under its stored name


def test_png_keeps_every_pixel_in_rgb_order():
    rgb = np.random.default_rng(0).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    data = encode_image(rgb, "png")
    as_opencv_reads_it = cv2.imdecode(data, cv2.IMREAD_COLOR)  # BGR: the file holds the colours, not our order
    np.testing.assert_array_equal(as_opencv_reads_it, rgb[..., ::-1])
    np.testing.assert_array_equal(decode_image(data, color=True), rgb)
    np.testing.assert_array_equal(decode_image(data, color=True, bgr=True), rgb[..., ::-1])
    mask = np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000  # 16-bit masks as they are
    back = decode_image(encode_image(mask, "png"), color=False)
    assert back.dtype == np.uint16 and np.array_equal(back, mask)


def test_jpeg_is_close_and_bad_bytes_are_named():
    rgb = np.zeros((16, 16, 3), np.uint8)
    rgb[..., 0] = 200  # red
    back = decode_image(encode_image(rgb, "jpg", jpeg_quality=95), color=True)
    assert np.abs(back.astype(int) - rgb).max() <= 3 and back[..., 0].mean() > 190
    with pytest.raises(ValueError, match="undecodable image bytes"):
        decode_image(np.frombuffer(b"not an image", np.uint8), color=True)


def test_a_shard_holds_its_attributes_and_its_sha256_is_its_bytes(tmp_path):
    path = tmp_path / "renders" / shard_name(0)
    path.parent.mkdir()
    digest = write_shard(path, [], {"part": "renders", "spec_hash": "abc", "num_keypoints": 9}, "png")
    assert digest == hashlib.sha256(path.read_bytes()).hexdigest()
    with h5py.File(path, "r") as f:
        assert dict(f.attrs) == {"format": SHARD_FORMAT, "format_version": SHARD_FORMAT_VERSION, "count": 0,
                                 "part": "renders", "spec_hash": "abc", "num_keypoints": 9}
    assert read_shard_attrs(path)["spec_hash"] == "abc"
    again = tmp_path / "again.h5"
    assert write_shard(again, [], {"part": "renders", "spec_hash": "abc", "num_keypoints": 9}, "png") == digest
    assert sorted(p.name for p in path.parent.iterdir()) == [shard_name(0)]  # no temporary left


def test_what_is_not_a_shard_has_no_attributes(tmp_path):
    (tmp_path / "x.h5").write_bytes(b"\x89HDF\r\n" + b"\0" * 100)
    assert read_shard_attrs(tmp_path / "x.h5") is None and read_shard_attrs(tmp_path / "none.h5") is None


def test_the_checksum_is_checked_before_the_first_read(tmp_path):
    path = tmp_path / shard_name(0)
    digest = write_shard(path, [], {"part": "renders", "num_keypoints": 9})
    assert len(ShardReader(path, digest)) == 0
    with pytest.raises(DatasetError, match=r"this shard is damaged: its sha256 is [0-9a-f]{16}\.\.\., the manifest "
                                           r"records 0000000000000000\.\.\."):
        len(ShardReader(path, "0" * 64))
    with pytest.raises(DatasetError, match="cannot read this shard"):
        len(ShardReader(tmp_path / "none.h5", digest))


def test_a_newer_format_is_refused_and_format_1_boxes_are_converted(tmp_path):
    """Format 1 counted a box's pixels (w = x_max - x_min + 1); BOP's boxes, format
    2's, are w = x_max - x_min: one less where the box is not empty."""
    newer = tmp_path / "newer.h5"
    with h5py.File(newer, "w") as f:
        f.attrs.update({"format": SHARD_FORMAT, "format_version": 99, "count": 0})
    with pytest.raises(DatasetError, match=r"format_version: expected one of \(1, 2\), got 99 "):
        len(ShardReader(newer))
    old = tmp_path / "old.h5"
    with h5py.File(old, "w") as f:
        f.attrs.update({"format": SHARD_FORMAT, "format_version": 1, "count": 1})
        f["instances/bbox_obj"] = np.array([[4, 5, 10, 3], [0, 0, 0, 0]], np.int32)
        f["instances/bbox_visib"] = np.array([[4, 5, 1, 1], [7, 8, 0, 0]], np.int32)
        f["instances/sample"] = np.array([0, 0])
    table = ShardReader(old).instance_table()
    np.testing.assert_array_equal(table["bbox_obj"], [[4, 5, 9, 2], [0, 0, 0, 0]])
    np.testing.assert_array_equal(table["bbox_visib"], [[4, 5, 0, 0], [7, 8, 0, 0]])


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
