"""COCO for the detectors (``export --format coco``) and the BOP export's
``scene_gt_coco.json``. The judge is pycocotools' own ``COCO`` and
``annToMask``, run on what we write and compared with the shards' masks;
Detectron2's ``load_coco_json`` and mmdet's ``CocoDataset`` cannot be
installed on a CPU-only machine without building them, so what their code
refuses or drops is checked here, rule by rule, as their source says it."""

from __future__ import annotations

import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from pvnet_data import PvnetDataError, open_dataset
from pvnet_data.formats.coco import (SceneCoco, Selection, categories, coco_box, export_coco, rle_counts,
                                     select_instances)
from pvnet_data_app import cli

from conftest import composite_changes

COCO = pytest.importorskip("pycocotools.coco", reason="pycocotools is a dependency of the COCO export").COCO


@pytest.fixture(scope="module")
def composites(make_dataset):
    """Composites by depth occlusion, 2 to 4 instances, some of them nearly hidden."""
    return make_dataset("comp", **composite_changes()) / "composites"


def _load(folder):
    return COCO(str(folder / "annotations.json"))


def _instances(ds):
    """(sample, instance number, instance dict, full-frame visible mask) of every instance."""
    for i in range(len(ds)):
        mask, instances = ds.read_mask(i)
        full = mask.full()
        for g, inst in enumerate(instances):
            yield i, g, inst, full == g + 1


@pytest.mark.parametrize("segmentation", ["rle", "polygon"])
def test_pycocotools_reads_our_masks_back_exactly(composites, tmp_path, segmentation):
    done = export_coco(composites, tmp_path / "c", segmentation=segmentation, progress=False)
    coco, ds = _load(tmp_path / "c"), open_dataset(composites)
    ids = ds.sample_ids()
    assert sorted(coco.imgs) == list(range(1, len(ds) + 1))  # every image listed
    kept = 0
    for i, g, inst, visible in _instances(ds):
        image = coco.imgs[i + 1]
        assert image["file_name"] == ids[i].replace("/", "_") + ".png"  # back from a detection to its sample
        assert (image["height"], image["width"]) == visible.shape
        anns = [a for a in coco.imgToAnns[i + 1] if np.array_equal(coco.annToMask(a).astype(bool), visible)]
        if inst["px_count_visib"] == 0 or inst["visib_fract"] < 0.1:
            assert not anns
            continue
        kept += 1
        (a,) = anns
        assert a["category_id"] == inst["obj_id"] and a["iscrowd"] == 0 and "ignore" not in a
        assert isinstance(a["area"], int) and a["area"] == inst["px_count_visib"] == visible.sum()
    assert kept == done.written == len(coco.anns) > 0
    assert done.below + done.empty + done.written == len(ds.instance_table()["obj_id"])


def test_boxes_are_cocos_pixel_extents_amodal_clipped(composites, tmp_path):
    export_coco(composites, tmp_path / "a", progress=False)
    export_coco(composites, tmp_path / "m", bbox="modal", progress=False)
    amodal, modal, ds = _load(tmp_path / "a"), _load(tmp_path / "m"), open_dataset(composites)
    from pycocotools import mask as coco_mask

    clipped = 0
    for a, m in zip(amodal.dataset["annotations"], modal.dataset["annotations"]):
        H, W = amodal.imgs[a["image_id"]]["height"], amodal.imgs[a["image_id"]]["width"]
        visible = modal.annToMask(m)
        ys, xs = np.nonzero(visible)
        assert m["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
        assert m["bbox"] == coco_mask.toBbox(modal.annToRLE(m)).astype(int).tolist()
        x, y, w, h = a["bbox"]
        assert 0 <= x and 0 <= y and x + w <= W and y + h <= H  # clipped to the image
        mx, my, mw, mh = m["bbox"]
        assert x <= mx and y <= my and mx + mw <= x + w and my + mh <= y + h  # holds the visible pixels
        clipped += x == 0 or y == 0 or x + w == W or y + h == H
    table = ds.instance_table()
    x, y, w, h = table["bbox_obj"].T
    reaching_out = (x < 0) | (y < 0) | (x + w >= 200) | (y + h >= 150)
    assert clipped and reaching_out.any()  # the clipping was exercised


def test_what_detectron2_and_mmdet_accept(composites, tmp_path):
    """Detectron2 ``load_coco_json``: asserts ``ignore`` is 0, unique ids,
    a non-empty bbox, category ids in ``categories``, and drops polygons of an
    odd length or under 3 points; mmdet ``CocoDataset.parse_data_info`` drops
    ``ignore``, a box that misses the image, ``area <= 0``, ``w < 1`` or ``h < 1``,
    and categories not found by name among its classes. Nothing must be
    dropped or refused."""
    for seg in ("rle", "polygon"):
        export_coco(composites, tmp_path / seg, segmentation=seg, progress=False)
        data = json.loads((tmp_path / seg / "annotations.json").read_text())
        cats = {c["id"]: c["name"] for c in data["categories"]}
        assert min(cats) >= 1 and len(set(cats.values())) == len(cats)
        sizes = {im["id"]: (im["width"], im["height"]) for im in data["images"]}
        assert len({a["id"] for a in data["annotations"]}) == len(data["annotations"])
        for a in data["annotations"]:
            assert a.get("ignore", 0) == 0 and len(a["bbox"]) == 4 and a["category_id"] in cats
            assert a["iscrowd"] == 0
            W, H = sizes[a["image_id"]]
            x, y, w, h = a["bbox"]
            assert max(0, min(x + w, W) - max(x, 0)) * max(0, min(y + h, H) - max(y, 0)) > 0
            assert a["area"] > 0 and w >= 1 and h >= 1
            if seg == "polygon":
                assert a["segmentation"] and all(len(p) % 2 == 0 and len(p) >= 6 for p in a["segmentation"])
            else:
                assert isinstance(a["segmentation"]["counts"], str)


def test_images_are_the_stored_bytes_and_the_export_is_reproducible(composites, tmp_path):
    export_coco(composites, tmp_path / "a", progress=False)
    export_coco(composites, tmp_path / "b", progress=False)
    assert (tmp_path / "a" / "annotations.json").read_bytes() == (tmp_path / "b" / "annotations.json").read_bytes()
    ds = open_dataset(composites)
    for i, sid in enumerate(ds.sample_ids()):
        data, fmt = ds.encoded_rgb(i)
        assert (tmp_path / "a" / "images" / f"{sid.replace('/', '_')}.{fmt}").read_bytes() == data


def test_min_visib_leaves_out_and_counts(composites, tmp_path, capsys):
    table = open_dataset(composites).instance_table()
    visible = table["px_count_visib"] > 0
    rc = cli.main(["export", str(composites), "--format", "coco", "--out", str(tmp_path / "c"), "--min-visib",
                   "0.5", "--quiet"])
    assert rc == 0
    below, empty = int((visible & (table["visib_fract"] < 0.5)).sum()), int((~visible).sum())
    assert below > 0
    said = capsys.readouterr().out
    assert f"{below} below --min-visib 0.5, {empty} with no visible pixel" in said
    assert len(_load(tmp_path / "c").anns) == len(table["obj_id"]) - below - empty


@pytest.mark.parametrize("args, said", [
    (["--min-visib", "1.5"], "--min-visib: expected a visible fraction from 0 to 1, got 1.5"),
    (["--task", "segment"], "--task: taken by --format yolo only, not coco"),
])


def test_bad_options_are_refused_before_the_first_byte(composites, tmp_path, capsys, args, said):
    out = tmp_path / "c"
    assert cli.main(["export", str(composites), "--format", "coco", "--out", str(out), *args]) == 2
    assert said in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_an_object_id_below_1_is_refused_naming_the_format():
    ds = SimpleNamespace(root="DS", objects={0: {"name": "a"}, 3: {"name": "a"}})
    with pytest.raises(PvnetDataError, match="--format coco: object id 0 cannot be a COCO category_id"):
        categories(ds, "coco")
    assert categories(ds, "yolo") == {0: "a_0", 3: "a_3"}  # shared names made unique


def test_rle_counts_are_column_major_runs_from_a_background_run():
    m = np.zeros((3, 4), bool)
    m[0, 0] = m[1:, 2] = True
    assert rle_counts(m) == {"counts": [0, 1, 6, 2, 3], "size": [3, 4]}
    from pycocotools import mask as coco_mask

    for seed in range(5):
        r = np.random.default_rng(seed).random((17, 23)) < 0.4
        rle = coco_mask.frPyObjects(rle_counts(r), 17, 23)
        assert np.array_equal(coco_mask.decode(rle).astype(bool), r)


@pytest.mark.gl
def test_bop_scene_gt_coco_is_what_calc_gt_coco_writes_from_the_bop_files(composites, tmp_path):
    """Each scene's ``scene_gt_coco.json``, checked against the BOP files
    beside it as ``calc_gt_coco.py --use_all_gt`` reads them: RLE of
    ``mask_visib/``, box of ``mask/`` (or of ``mask_visib/`` for ``_modal``)
    with the + 1, ``ignore`` from ``scene_gt_info.json``."""
    from pycocotools import mask as coco_mask

    from pvnet_data import export_bop
    from pvnet_data.renderers import RendererFactory

    root = export_bop(composites, tmp_path / "BOPDS", RendererFactory("osmesa", 1), progress=False)
    scene = root / "train" / "000001"
    gt, info = (json.loads((scene / f).read_text()) for f in ("scene_gt.json", "scene_gt_info.json"))
    obj_ids = sorted(int(k) for k in json.loads((root / "models" / "models_info.json").read_text()))
    ignored = 0
    for suffix, folder in (("", "mask"), ("_modal", "mask_visib")):
        coco = json.loads((scene / f"scene_gt_coco{suffix}.json").read_text())
        assert coco["categories"] == [{"id": i, "name": str(i), "supercategory": "BOPDS"} for i in obj_ids]
        assert [im["id"] for im in coco["images"]] == sorted(int(k) for k in gt)
        anns = iter(coco["annotations"])
        n = 0
        for im in sorted(gt, key=int):
            for k, inst in enumerate(gt[im]):
                visib = cv2.imread(str(scene / "mask_visib" / f"{int(im):06d}_{k:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
                box_of = cv2.imread(str(scene / folder / f"{int(im):06d}_{k:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
                if not visib.any() or not box_of.any():
                    continue
                a, n = next(anns), n + 1
                ys, xs = np.nonzero(box_of)
                assert a["id"] == n and a["image_id"] == int(im) and a["category_id"] == inst["obj_id"]
                assert a["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
                assert isinstance(a["segmentation"]["counts"], list)
                rle = coco_mask.frPyObjects(a["segmentation"], *a["segmentation"]["size"])
                assert np.array_equal(coco_mask.decode(rle).astype(bool), visib)
                assert a["area"] == visib.sum() and a["iscrowd"] == 0
                assert (a["width"], a["height"]) == (visib.shape[1], visib.shape[0])
                assert a["ignore"] is (info[im][k]["visib_fract"] < 0.1)
        assert next(anns, None) is None and n > 0


def test_scene_coco_marks_ignore_below_a_tenth_and_skips_empty_masks_as_the_script_does(tmp_path):
    scene = SceneCoco()
    scene.add_image(7, "rgb/000007.png", 6, 4)
    whole, visible, nothing = np.zeros((4, 6), bool), np.zeros((4, 6), bool), np.zeros((4, 6), bool)
    whole[1:3, 1:5], visible[1:3, 2:4] = True, True
    scene.add_instance(3, visible, whole, 0.0999)  # ignore
    scene.add_instance(3, nothing, whole, 0.0)  # nothing visible: skipped, no id taken
    scene.add_instance(5, visible, nothing, 0.5)  # no whole mask: skipped in the amodal file only
    scene.add_instance(5, visible, whole, 0.1)  # not ignored at exactly a tenth
    root = tmp_path / ".DS.tmp-123"  # the staged folder of an export to DS
    (root / "models").mkdir(parents=True)
    (root / "models" / "models_info.json").write_text(json.dumps({"5": {}, "3": {}}))
    (root / "test" / "000001").mkdir(parents=True)
    scene.write(root / "test" / "000001")
    amodal, modal = (json.loads((root / "test" / "000001" / f).read_text())
                     for f in ("scene_gt_coco.json", "scene_gt_coco_modal.json"))
    assert amodal["categories"] == [{"id": 3, "name": "3", "supercategory": "DS"},
                                    {"id": 5, "name": "5", "supercategory": "DS"}]
    assert amodal["info"]["description"] == "DS_test"
    assert [(a["id"], a["category_id"], a["ignore"], a["bbox"]) for a in amodal["annotations"]] == [
        (1, 3, True, [1, 1, 4, 2]), (2, 5, False, [1, 1, 4, 2])]
    assert [(a["id"], a["category_id"], a["ignore"], a["bbox"]) for a in modal["annotations"]] == [
        (1, 3, True, [2, 1, 2, 2]), (2, 5, False, [2, 1, 2, 2]), (3, 5, False, [2, 1, 2, 2])]
    assert amodal["annotations"][0]["area"] == 4 and amodal["images"][0]["id"] == 7


def test_instances_without_visible_pixels_or_below_min_visib_are_left_out_and_counted():
    chosen = Selection(0.25)
    keep = select_instances([{"px_count_visib": 0, "visib_fract": 0.0}, {"px_count_visib": 5, "visib_fract": 0.2},
                             {"px_count_visib": 9, "visib_fract": 0.25}], chosen)
    none = select_instances([], chosen)
    assert keep == [2] and none == []
    assert (chosen.written, chosen.below, chosen.empty, chosen.images, chosen.without) == (1, 1, 1, 2, 1)


@pytest.mark.gl
def test_cut_composites_with_their_own_K_are_exported_as_they_are(cut_composites, tmp_path):
    from pvnet_data import export_bop
    from pvnet_data.renderers import RendererFactory

    cut = cut_composites
    ds = open_dataset(cut)
    table, image_K = ds.instance_table(), np.stack([ds[i]["K"] for i in range(len(ds))])
    assert not np.allclose(table["K"], image_K[table["sample"]])  # BOP could not hold them
    with pytest.raises(PvnetDataError, match="its own intrinsics"):
        export_bop(cut, tmp_path / "b", RendererFactory("osmesa", 1), progress=False)
    done = export_coco(cut, tmp_path / "c", progress=False)
    assert done.written == len(_load(tmp_path / "c").anns) > 0


def test_amodal_box_is_clipped_and_holds_every_visible_pixel():
    visible = np.zeros((10, 20), bool)
    visible[2:5, 15:20] = True  # columns 15 to 19, rows 2 to 4
    inside = {"bbox_obj": [12, 1, 30, 5]}  # BOP's box: columns 12 to 42, rows 1 to 6
    assert coco_box(inside, visible, "amodal") == [12, 1, 8, 6]  # clipped at the image's right edge
    assert coco_box(inside, visible, "modal") == [15, 2, 5, 3]
    narrower = {"bbox_obj": [16, 3, 1, 0]}  # an imported mask reaching past the rendered silhouette
    assert coco_box(narrower, visible, "amodal") == [15, 2, 5, 3]
    assert coco_box({"bbox_obj": [-1, -1, -1, -1]}, visible, "amodal") == [15, 2, 5, 3]


def test_every_image_is_listed_also_with_no_instance_left(composites, tmp_path):
    done = export_coco(composites, tmp_path / "c", min_visib=1.0, progress=False)
    coco = _load(tmp_path / "c")
    assert len(coco.imgs) == len(open_dataset(composites)) == done.images
    empty = [i for i in coco.imgs if not coco.imgToAnns[i]]
    assert len(empty) == done.without > 0
