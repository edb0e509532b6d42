"""BOP-webdataset out: each image's members are what our BOP export writes of
it (read back from the export's own files, not from the code that wrote
them), the shards are bop_toolkit's layout and shuffle, the same bytes for any
number of workers, and bad input is refused before anything is written.
bop_toolkit's own converters and readers judge the export in
benchmarks/bop_webdataset_judge.py (docs/real-data.md)."""

from __future__ import annotations

import json
import tarfile

import cv2
import numpy as np
import pytest

from pvnet_data_app import cli
from pvnet_data import PvnetDataError, open_dataset
from pvnet_data.formats.bop_webdataset import export_bop_webdataset, mask_to_rle, rle_to_mask, shuffled_shards
from pvnet_data.renderers import RendererFactory

from conftest import composite_changes

pytestmark = pytest.mark.gl
FACTORY = RendererFactory("osmesa", 1)


def _members(folder):
    out = {}
    for shard in sorted(folder.glob("shard-*.tar")):
        with tarfile.open(shard) as tar:
            for m in tar.getmembers():
                key, suffix = m.name.split(".", 1)
                out.setdefault(key, {})[suffix] = (tar.extractfile(m).read(), m, shard.name)
    return out


def _rle_by_hand(mask):
    """bop_toolkit's RLE spelled out pixel by pixel: runs of equal values in
    column-major order, the first a run of zeros."""
    counts, value, run = [], False, 0
    for x in range(mask.shape[1]):
        for y in range(mask.shape[0]):
            if bool(mask[y, x]) != value:
                counts.append(run)
                value, run = not value, 0
            run += 1
    counts.append(run)
    return {"counts": counts, "size": list(mask.shape)}


@pytest.mark.parametrize("case", ["random", "first_pixel_set", "empty", "full"])
def test_rle_is_bop_toolkits_column_major_runs(case):
    rng = np.random.default_rng(1)
    mask = {"random": rng.random((7, 5)) < 0.4, "empty": np.zeros((3, 4), bool), "full": np.ones((3, 4), bool),
            "first_pixel_set": np.eye(4, 6, dtype=bool)}[case]
    rle = mask_to_rle(mask)
    assert rle == _rle_by_hand(mask)
    assert np.array_equal(rle_to_mask(rle, mask.shape), mask)
    with pytest.raises(ValueError, match="differs from the image's"):
        rle_to_mask(rle, (mask.shape[1] + 2, mask.shape[0]))
    with pytest.raises(ValueError, match="add up to"):
        rle_to_mask({"counts": rle["counts"] + [1], "size": rle["size"]})


def test_members_are_what_the_bop_export_writes(wds_source, wds_export, wds_bop_export):
    """Per key, the members equal the BOP export's files of that image: JSON
    entries, depth and mask PNGs decoded; the colour image is the shard's own
    bytes."""
    ds = open_dataset(wds_source)
    rgb_bytes = {}
    members = _members(wds_export)
    assert len(members) == len(ds)
    scenes = {}
    for part_no, part in enumerate(ds.parts, start=1):
        sub = open_dataset(wds_source / part)
        for i in range(len(sub)):
            rgb_bytes[f"{part_no:06d}_{int(sub[i]['index']):06d}"] = sub.encoded_rgb(i)[0]
    for key, m in members.items():
        scene, im = key.split("_")
        folder = wds_bop_export / "train" / scene
        if scene not in scenes:
            scenes[scene] = {n: json.loads((folder / f"scene_{n}.json").read_text())
                             for n in ("camera", "gt", "gt_info")}
        assert sorted(m) == ["camera.json", "depth.png", "gt.json", "gt_info.json", "mask.json", "mask_visib.json",
                             "rgb.jpg"]
        assert m["rgb.jpg"][0] == rgb_bytes[key]
        for name in ("camera", "gt", "gt_info"):
            assert json.loads(m[f"{name}.json"][0]) == scenes[scene][name][str(int(im))]
        depth = cv2.imdecode(np.frombuffer(m["depth.png"][0], np.uint8), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(depth, cv2.imread(str(folder / "depth" / f"{im}.png"), cv2.IMREAD_UNCHANGED))
        for kind in ("mask", "mask_visib"):
            rles = json.loads(m[f"{kind}.json"][0])
            assert sorted(rles, key=int) == [str(g) for g in range(len(scenes[scene]["gt"][str(int(im))]))]
            for g, rle in rles.items():
                png = cv2.imread(str(folder / kind / f"{im}_{int(g):06d}.png"), cv2.IMREAD_UNCHANGED) > 0
                assert np.array_equal(rle_to_mask(rle, depth.shape), png)
        for _, info, _ in m.values():
            assert (info.mtime, info.uid, info.gid, info.uname, info.mode) == (0, 0, 0, "", 0o644)


def test_shards_follow_bop_toolkits_shuffle_and_key_to_shard(wds_export):
    members = _members(wds_export)
    key_to_shard = json.loads((wds_export / "key_to_shard.json").read_text())
    expected = shuffled_shards(list(members), 4, 3)
    order = sorted(members)
    np.random.RandomState(3).shuffle(order)  # bop_toolkit's converter, given sorted keys
    assert [k for shard in expected for k in shard] == order
    for s, keys in enumerate(expected):
        with tarfile.open(wds_export / f"shard-{s:06d}.tar") as tar:
            names = tar.getnames()
        assert list(dict.fromkeys(n.split(".")[0] for n in names)) == keys
        assert all(key_to_shard[k] == s for k in keys)
    assert len(key_to_shard) == len(members) and max(len(k) for k in expected) <= 4
    assert sorted(p.name for p in wds_export.iterdir() if not p.name.startswith(".")) == [
        "camera.json", "camera_composites.json", "camera_renders.json", "key_to_shard.json", "models",
        "models_eval", "pvnet_data_objects.json", "shard-000000.tar", "shard-000001.tar", "shard-000002.tar"]
    assert (wds_export / "models" / "models_info.json").is_file()
    assert (wds_export / "models_eval" / "obj_000001.ply").is_file()


def test_the_same_bytes_whatever_the_workers(wds_source, wds_export, tmp_path):
    out = tmp_path / "two"
    assert cli.main(["export", str(wds_source), "--format", "bop-webdataset", "--out", str(out), "--maxcount", "4",
                     "--seed", "3", "--workers", "2", "--gl", "osmesa", "--quiet"]) == 0
    for p in sorted(wds_export.rglob("*")):
        if p.is_file() and not p.name.startswith("."):
            assert (out / p.relative_to(wds_export)).read_bytes() == p.read_bytes(), p.name


def test_bad_input_is_refused_before_anything_is_written(make_dataset, wds_source, tmp_path, capsys, monkeypatch):
    src = make_dataset("cut-src", renders={"count": 6, "viewpoints": {"distance_m": [0.3, 0.45]}})
    cut = make_dataset("cut", **composite_changes(count=3, instances=[1, 2], source=str(src / "renders"),
                                                  source_min_visib_fract=0.5, scale=[0.8, 1.2]))
    out = tmp_path / "refused"
    with pytest.raises(PvnetDataError, match="its own intrinsics"):
        export_bop_webdataset(cut, out, FACTORY, progress=False)
    with pytest.raises(PvnetDataError, match="--maxcount: expected a positive number"):
        export_bop_webdataset(wds_source, out, FACTORY, maxcount=0, progress=False)
    assert cli.main(["export", str(wds_source), "--format", "linemod", "--out", str(out), "--xyz"]) != 0
    assert "--xyz: object coordinates are written by --format bop and bop-webdataset only" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())

    import pvnet_data.formats.bop_webdataset as mod

    real, made = mod.image_members, []

    def failing(image, rgb):  # the fourth image fails: nothing of the export is left
        made.append(image.key)
        if len(made) == 4:
            raise OSError("no space left on device")
        return real(image, rgb)

    monkeypatch.setattr(mod, "image_members", failing)
    with pytest.raises(OSError, match="no space"):
        export_bop_webdataset(wds_source, out, FACTORY, maxcount=4, progress=False)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("obj_id", [0, 1000000])
def test_an_object_id_bop_cannot_write_is_refused(obj_id, tmp_path):
    from types import SimpleNamespace

    from pvnet_data.formats.bop_export import check_bop_exportable

    ds = SimpleNamespace(root=tmp_path, objects={obj_id: {"name": "x"}}, shards=lambda: [])
    with pytest.raises(PvnetDataError, match=rf"object id {obj_id} cannot be written in BOP's format, whose ids "
                                             r"are 1 to 999999"):
        check_bop_exportable(ds)
