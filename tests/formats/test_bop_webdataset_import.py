"""BOP-webdataset in: shards (ours, and laid out as the organisers' are) back
into our data sets, the same samples as importing the scenewise BOP export of
the same data, the colour bytes never encoded again; damaged shards refused
naming the shard and key, before anything is written."""

from __future__ import annotations

import io
import json
import shutil
import tarfile

import numpy as np
import pytest

from pvnet_data import DatasetError, ImportSettings, import_dataset, open_dataset
from pvnet_data.renderers import RendererFactory

pytestmark = pytest.mark.gl
FACTORY = RendererFactory("osmesa", 1)


def _import(source, out, layout="bop-webdataset", **settings):
    return import_dataset(ImportSettings(layout=layout, source=source, out=out, **settings), FACTORY, workers=1,
                          progress=False)


def _by_source(ds, webdataset: bool) -> dict:
    out = {}
    for i in range(len(ds)):
        s = ds[i]
        src = s["params"]["source"].split("/")
        out[src[-1] if webdataset else f"{src[1]}_{src[2]}"] = (i, s)
    return out


def test_import_gives_the_samples_of_the_scenewise_export(wds_source, wds_export, wds_bop_export, tmp_path):
    ours = open_dataset(_import(wds_export, tmp_path / "a"))
    bop = open_dataset(_import(wds_bop_export, tmp_path / "b", layout="bop"))
    source = open_dataset(wds_source)
    a, b = _by_source(ours, True), _by_source(bop, False)
    assert sorted(a) == sorted(b) and len(a) == len(source)
    stored = {}
    for part_no, part in enumerate(source.parts, start=1):
        sub = open_dataset(wds_source / part)
        for i in range(len(sub)):
            stored[f"{part_no:06d}_{int(sub[i]['index']):06d}"] = sub.encoded_rgb(i)[0]
    for key, (i, x) in a.items():
        y = b[key][1]
        for name in ("rgb", "mask", "depth", "K"):
            assert np.array_equal(x[name], y[name]), (key, name)
        assert len(x["instances"]) == len(y["instances"])
        for p, q in zip(x["instances"], y["instances"]):
            for field in ("obj_id", "R", "t", "px_count_all", "px_count_visib", "bbox_obj", "bbox_visib",
                          "keypoints_2d"):
                assert np.allclose(np.asarray(p[field], float), np.asarray(q[field], float)), (key, field)
        assert ours.encoded_rgb(i) == (stored[key], "jpg")  # the source's own bytes, both ways


def _rewrite(shard, change):
    """Rewrite the tar ``shard`` with ``change(name, data)`` -> (name, data) or None (left out)."""
    with tarfile.open(shard) as tar:
        members = [(m.name, tar.extractfile(m).read()) for m in tar.getmembers()]
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for name, data in members:
            kept = change(name, data)
            if kept is not None:
                info = tarfile.TarInfo(kept[0])
                info.size = len(kept[1])
                tar.addfile(info, io.BytesIO(kept[1]))
    shard.write_bytes(buf.getvalue())


def _first_key(folder, shard=0):
    with tarfile.open(folder / f"shard-{shard:06d}.tar") as tar:
        return tar.getnames()[0].split(".")[0]


def test_damaged_shards_are_refused_naming_shard_and_key(wds_export, tmp_path):
    def refused(folder, match):
        out = tmp_path / "out"
        with pytest.raises(DatasetError, match=match):
            _import(folder, out)
        assert not out.exists()

    def copy(name):
        folder = tmp_path / name
        shutil.copytree(wds_export, folder)
        return folder

    cut = copy("cut")
    data = (cut / "shard-000001.tar").read_bytes()
    (cut / "shard-000001.tar").write_bytes(data[:len(data) // 2])
    refused(cut, r"shard-000001\.tar: cut short: member \d+_\d+\.\w+.* needs \d+ bytes")

    missing = copy("missing")
    key = _first_key(missing, 2)
    _rewrite(missing / "shard-000002.tar", lambda n, d: None if n == f"{key}.gt.json" else (n, d))
    refused(missing, rf"shard-000002\.tar: key {key}: no gt\.json member")

    lost = copy("lost")
    table = json.loads((lost / "key_to_shard.json").read_text())
    table["000009_000001"] = 1
    (lost / "key_to_shard.json").write_text(json.dumps(table))
    refused(lost, r"key_to_shard\.json: key 000009_000001: in shard-000001\.tar, it says, but no shard here holds it")

    bad = copy("rle")
    key = _first_key(bad)

    def shrink(name, data):
        if name != f"{key}.mask_visib.json":
            return name, data
        rles = json.loads(data)
        rles["0"]["size"] = [rles["0"]["size"][0] - 1, rles["0"]["size"][1]]
        return name, json.dumps(rles).encode()

    _rewrite(bad / "shard-000000.tar", shrink)
    refused(bad, rf"shard-000000\.tar: key {key}: {key}\.mask_visib\.json instance 0: size \d+x\d+ \(HxW\) "
                 r"differs from the image's")

    bare = copy("bare")
    shutil.rmtree(bare / "models")
    refused(bare, "no models/models_info.json beside the shards.*give BOP models .* with --models DIR")


def test_the_organisers_layout_models_above_and_no_key_to_shard(wds_export, tmp_path):
    """A BOP data set's train_pbr_web/ (models in the folder above), and shards
    with no key_to_shard.json beside them (MegaPose's is a download of its own)."""
    bop = tmp_path / "lm"
    (bop / "train_pbr_web").mkdir(parents=True)
    for p in wds_export.glob("shard-*.tar"):
        shutil.copy(p, bop / "train_pbr_web" / p.name)
    shutil.copytree(wds_export / "models", bop / "models")
    ds = open_dataset(_import(bop / "train_pbr_web", tmp_path / "a", split="train_pbr"))
    assert ds.parts == ["train_pbr"] and len(ds) == 9
    models = tmp_path / "models_elsewhere"
    shutil.copytree(wds_export / "models", models / "models")
    shutil.rmtree(bop / "models")
    assert len(open_dataset(_import(bop / "train_pbr_web", tmp_path / "b", models=str(models)))) == 9


def test_an_interrupted_import_resumes(wds_export, tmp_path):
    out = _import(wds_export, tmp_path / "a", shard_size=4)
    shards = sorted((out / "train").glob("shard-*.h5"))
    first = {p.name: p.read_bytes() for p in shards}
    assert len(shards) == 3
    kept = shards[0].stat().st_mtime_ns
    shards[1].unlink()  # as if the run had stopped there
    _import(wds_export, out, shard_size=4)
    assert shards[0].stat().st_mtime_ns == kept  # kept, not made again
    assert {p.name: p.read_bytes() for p in sorted((out / "train").glob("shard-*.h5"))} == first
    assert len(open_dataset(out)) == 9
