"""LINEMOD and clean-pvnet's custom layout, in and out (pvnet_data.formats.linemod):
exports that clean-pvnet reads as they are, checked against a hand-written
PLY reader, OpenCV's projection and HDF5 read directly; imports of LINEMOD
written here from its description, its splits kept apart; a custom export
read back the same."""

from __future__ import annotations


import cv2
import h5py
import numpy as np
import pytest
import trimesh

from pvnet_data import PvnetDataError, export_clean_pvnet, export_linemod, open_dataset
from pvnet_data.formats.common import ImportSettings
from pvnet_data.formats.real import import_dataset
from pvnet_data.renderers import RendererFactory

from conftest import LINEMOD_K, composite_changes
from formats.conftest import RENDERS, read_json, read_mask

pytestmark = pytest.mark.gl
FACTORY = RendererFactory("osmesa", 1)


def _parse_ascii_ply(path):
    lines = path.read_text().splitlines()
    assert lines[0] == "ply" and lines[1] == "format ascii 1.0"
    end = lines.index("end_header")
    n = next(int(x.split()[-1]) for x in lines if x.startswith("element vertex"))
    props = [x.split()[-1] for x in lines[:end] if x.startswith("property") and "list" not in x]
    rows = np.array([[float(v) for v in line.split()] for line in lines[end + 1:end + 1 + n]])
    return dict(zip(props, rows.T))


@pytest.fixture(scope="module")
def mixed(make_dataset):
    """Composites with 1 to 3 instances of the one object: some images hold one."""
    return make_dataset("comp13", **composite_changes(instances=[1, 3])) / "composites"


@pytest.fixture(scope="module")
def custom_export(mixed, tmp_path_factory):
    return export_clean_pvnet(mixed, tmp_path_factory.mktemp("cpv") / "custom", progress=False)


def test_custom_model_is_ascii_with_our_geometry(mixed, custom_export):
    ply = _parse_ascii_ply(custom_export / "model.ply")
    ours = trimesh.load(open_dataset(mixed).objects[1]["model_path"], process=False)
    np.testing.assert_allclose(np.stack([ply["x"], ply["y"], ply["z"]], 1), ours.vertices, atol=1e-7)
    assert {"nx", "red"} <= set(ply)


def test_custom_writes_our_keypoints_and_cocos_annotations(mixed, custom_export):
    ds = open_dataset(mixed)
    o = ds.objects[1]
    np.testing.assert_allclose(np.loadtxt(custom_export / "fps.txt"), o["keypoints_3d"][:-1], atol=1e-12)
    coco = read_json(custom_export / "train.json")
    index = read_json(custom_export / "index.json")["exported"]
    by_id = {ds[i]["id"]: i for i in range(len(ds))}
    assert len(coco["images"]) == len(coco["annotations"]) == len(index)
    for img, ann, e in zip(coco["images"], coco["annotations"], index):
        s = ds[by_id[e["sample"]]]
        inst = s["instances"][e["instance"]]
        rvec, _ = cv2.Rodrigues(inst["R"])
        fps_2d, _ = cv2.projectPoints(o["keypoints_3d"][:-1], rvec, inst["t"], inst["K"], None)
        np.testing.assert_allclose(ann["fps_2d"], fps_2d[:, 0], atol=1e-6)
        np.testing.assert_allclose(ann["corner_3d"], o["corners_3d"], atol=1e-12)
        np.testing.assert_allclose(np.asarray(ann["pose"]), np.concatenate([inst["R"], inst["t"][:, None]], 1))
        assert img["file_name"] == f"data/custom/{e['file']}" and ann["cls"] == "cat" and ann["type"] == "real"
        mask = read_mask(custom_export / e["mask"])
        assert np.array_equal(mask, s["mask"] == e["instance"] + 1)


def test_custom_skips_images_with_several_instances_of_the_object(mixed, custom_export):
    ds = open_dataset(mixed)
    index = read_json(custom_export / "index.json")
    counts = {s["id"]: sum(i["obj_id"] == 1 for i in s["instances"]) for s in ds}
    assert {e["sample"] for e in index["exported"]} == {k for k, n in counts.items() if n == 1}
    assert {e["sample"] for e in index["skipped"]} == {k for k, n in counts.items() if n > 1}
    assert index["skipped"] and index["exported"]  # 1 to 3 instances of the one object


def test_custom_copies_stored_image_bytes(make_dataset, tmp_path):
    jpg = make_dataset("io-jpg", **RENDERS, **{"output.image_format": "jpg"})
    out = export_clean_pvnet(jpg, tmp_path / "c", progress=False)
    png = export_clean_pvnet(make_dataset("io", **RENDERS), tmp_path / "p", progress=False)
    with h5py.File(jpg / "renders" / "shard-00000.h5", "r") as f:
        stored = bytes(np.asarray(f["rgb"][0], np.uint8))
    assert (out / "rgb" / "0.jpg").read_bytes() == stored
    assert (png / "rgb" / "0.png").is_file() and not (png / "rgb" / "0.jpg").exists()


def test_linemod_layout_and_its_refusals(make_dataset, renders, tmp_path):
    with pytest.raises(PvnetDataError, match="LINEMOD's"):
        export_linemod(renders, tmp_path / "k", progress=False)
    assert not (tmp_path / "k").exists()
    lm = make_dataset("lm", camera={"width": 640, "height": 480, "K": LINEMOD_K},
                      renders={"count": 3, "viewpoints": {"distance_m": [0.5, 0.7]}})
    with pytest.raises(PvnetDataError, match="--class"):
        export_linemod(lm, tmp_path / "c", cls="bunny", progress=False)
    out = export_linemod(lm, tmp_path / "lm", progress=False)
    d = out / "duck"
    assert sorted(p.name for p in d.iterdir()) == ["JPEGImages", "duck.ply", "farthest.txt", "mask", "pose",
                                                  "symmetry.json", "train.txt"]
    assert (d / "train.txt").read_text().splitlines()[0] == "data/linemod/duck/JPEGImages/000000.jpg"
    mask = cv2.imread(str(d / "mask" / "0000.png"), cv2.IMREAD_UNCHANGED)
    assert mask.ndim == 3  # clean-pvnet reads its first channel
    np.testing.assert_allclose(np.loadtxt(d / "farthest.txt"), open_dataset(lm).objects[1]["keypoints_3d"][:-1])


def test_linemod_splits_are_kept_apart(write_linemod, tmp_path):
    poses = write_linemod(tmp_path / "linemod")
    tr = open_dataset(import_dataset(ImportSettings("linemod", tmp_path / "linemod", tmp_path / "tr", split="train"),
                                     FACTORY, progress=False))
    te = open_dataset(import_dataset(ImportSettings("linemod", tmp_path / "linemod", tmp_path / "te", split="test"),
                                     FACTORY, progress=False))
    assert [s["params"]["source"] for s in tr] == ["cat/JPEGImages/000000.jpg", "cat/JPEGImages/000002.jpg"]
    assert [s["params"]["source"] for s in te] == ["cat/JPEGImages/000001.jpg", "cat/JPEGImages/000003.jpg"]
    for s, (R, t, mask) in zip(te, poses[1::2]):
        inst = s["instances"][0]
        assert inst["obj_id"] == 6 and s["kind"] == "real"
        np.testing.assert_allclose(inst["R"], R, atol=1e-6)
        np.testing.assert_array_equal(s["mask"] == 1, mask)
        np.testing.assert_allclose(s["K"], LINEMOD_K)
        assert inst["px_count_all"] == mask.sum()  # fully in view: the whole silhouette is the mask
    assert not te.objects[6]["symmetric"]


def test_clean_pvnet_export_and_custom_import(renders, tmp_path):
    root = renders
    out = export_clean_pvnet(root, tmp_path / "custom", progress=False)
    assert (out / "model.ply").is_file() and (out / "camera.txt").is_file() and (out / "diameter.txt").is_file()
    pose0 = np.load(out / "pose" / "pose0.npy")
    assert pose0.shape == (3, 4)
    back = open_dataset(import_dataset(ImportSettings("custom", out, tmp_path / "back", split="train"), FACTORY,
                                       progress=False))
    a = open_dataset(root)
    assert len(back) == len(a)
    for sa, sb in zip(a, back):
        np.testing.assert_allclose(sb["instances"][0]["R"], sa["instances"][0]["R"], atol=1e-9)
        np.testing.assert_array_equal(sb["mask"], sa["mask"])
        np.testing.assert_allclose(sb["K"], sa["K"], atol=1e-9)
        np.testing.assert_allclose(sb["instances"][0]["keypoints_2d"], sa["instances"][0]["keypoints_2d"], atol=1e-5)
