"""YOLO for Ultralytics (``export --format yolo``). Ultralytics' own dataset
checks (``check_det_dataset``, its ``YOLODataset`` reading every label) run
where it is installed and skip, saying so, where it is not; its polygon
rasteriser's rule (``polygon2mask``: vertices truncated to integers, then
``cv2.fillPoly``) is applied here either way, to composites with occlusion."""

from __future__ import annotations

import importlib.util

import cv2
import numpy as np
import pytest
import yaml

from pvnet_data import open_dataset
from pvnet_data.formats.coco import coco_box
from pvnet_data.formats.yolo import export_yolo
from pvnet_data_app import cli

from conftest import composite_changes

HAS_ULTRALYTICS = importlib.util.find_spec("ultralytics") is not None


@pytest.fixture(scope="module")
def composites(make_dataset):
    return make_dataset("comp", **composite_changes()) / "composites"


def _labels(folder, stem):
    rows = (folder / "labels" / f"{stem}.txt").read_text().splitlines()
    return [np.array(r.split(), np.float64) for r in rows]


def _kept(ds, min_visib=0.1):
    for i, sid in enumerate(ds.sample_ids()):
        mask, instances = ds.read_mask(i)
        full = mask.full()
        yield sid.replace("/", "_"), [(inst, full == g + 1) for g, inst in enumerate(instances)
                                      if inst["px_count_visib"] > 0 and inst["visib_fract"] >= min_visib]


def test_detect_labels_are_normalised_coco_boxes_class_by_object_order(composites, tmp_path):
    out = tmp_path / "y"
    done = export_yolo(composites, out, progress=False)
    ds = open_dataset(composites)
    data = yaml.safe_load((out / "data.yaml").read_text())
    assert data["names"] == {k: ds.objects[o]["name"] for k, o in enumerate(sorted(ds.objects))}
    assert data["obj_ids"] == sorted(ds.objects) and data["train"] == data["val"] == "images"
    written = 0
    for stem, kept in _kept(ds):
        assert (out / "images" / f"{stem}.png").is_file()
        rows = _labels(out, stem)
        assert len(rows) == len(kept)
        for row, (inst, visible) in zip(rows, kept):
            H, W = visible.shape
            x, y, w, h = coco_box(inst, visible, "amodal")
            assert row[0] == sorted(ds.objects).index(inst["obj_id"])
            assert np.allclose(row[1:], [(x + w / 2) / W, (y + h / 2) / H, w / W, h / H], atol=1e-6)
            assert (row[1:] >= 0).all() and (row[1:] <= 1).all()
        written += len(rows)
    assert written == done.written > 0


def test_segment_polygons_cover_the_visible_masks(composites, tmp_path):
    """Rasterised as Ultralytics' polygon2mask does, each polygon misses none
    of its mask's pixels (no piece was left out) and a one-piece mask comes
    back exactly; the one kind of wrong pixel is a cut joining two pieces
    (about as many pixels as the gap between them), so an instance split by an
    occluder covers its mask to IoU >= 0.95 from 100 visible pixels on."""
    out = tmp_path / "y"
    done = export_yolo(composites, out, task="segment", progress=False)
    assert done.pieces_dropped == 0
    split = 0
    for stem, kept in _kept(open_dataset(composites)):
        for row, (inst, visible) in zip(_labels(out, stem), kept):
            H, W = visible.shape
            poly = (row[1:].reshape(-1, 2) * [W, H]).astype(np.int32)
            back = np.zeros((H, W), np.uint8)
            cv2.fillPoly(back, [poly], 1)
            back = back.astype(bool)
            assert not (visible & ~back).any()
            iou = (back & visible).sum() / (back | visible).sum()
            if cv2.connectedComponents(visible.astype(np.uint8), connectivity=8)[0] == 2:
                assert iou == 1.0
            else:
                split += 1
                assert iou >= 0.95 or visible.sum() < 100
    assert split > 0  # occlusion split some instances into pieces


def test_reproducible_and_stored_bytes(composites, tmp_path):
    for name in ("a", "b"):
        export_yolo(composites, tmp_path / name, task="segment", progress=False)
    for f in sorted((tmp_path / "a" / "labels").iterdir()):
        assert f.read_bytes() == (tmp_path / "b" / "labels" / f.name).read_bytes()
    ds = open_dataset(composites)
    data, fmt = ds.encoded_rgb(0)
    assert (tmp_path / "a" / "images" / f"{ds.sample_ids()[0].replace('/', '_')}.{fmt}").read_bytes() == data


def test_bbox_with_segment_is_refused_before_the_first_byte(composites, tmp_path, capsys):
    out = tmp_path / "y"
    rc = cli.main(["export", str(composites), "--format", "yolo", "--task", "segment", "--bbox", "amodal", "--out",
                   str(out)])
    assert rc == 2 and "--bbox: --format yolo --task segment writes polygons" in capsys.readouterr().err
    assert not out.exists()
    assert cli.main(["export", str(composites), "--format", "yolo", "--segmentation", "rle", "--out", str(out)]) == 2
    assert "--segmentation: taken by --format coco only, not yolo" in capsys.readouterr().err


@pytest.mark.skipif(not HAS_ULTRALYTICS, reason="Ultralytics is not installed (pip install ultralytics: it pulls "
                                                "opencv-python and torch, so it is no dependency of ours)")


@pytest.mark.parametrize("task", ["detect", "segment"])
def test_ultralytics_own_checks_accept_it(composites, tmp_path, task):
    from ultralytics.data import YOLODataset
    from ultralytics.data.utils import check_det_dataset

    done = export_yolo(composites, tmp_path / "y", task=task, progress=False)
    data = check_det_dataset(str(tmp_path / "y" / "data.yaml"))
    labels = YOLODataset(img_path=data["train"], data=data, task=task, augment=False).get_labels()
    assert len(labels) == done.images and sum(len(lb["cls"]) for lb in labels) == done.written


@pytest.mark.gl
def test_cut_composites_with_their_own_K_are_exported_as_they_are(cut_composites, tmp_path):
    done = export_yolo(cut_composites, tmp_path / "y", progress=False)
    assert done.written == sum(len(f.read_text().splitlines()) for f in (tmp_path / "y" / "labels").iterdir()) > 0


def test_an_image_with_no_instance_left_gets_an_empty_label_file(composites, tmp_path):
    done = export_yolo(composites, tmp_path / "y", min_visib=1.0, progress=False)
    files = sorted((tmp_path / "y" / "labels").iterdir())
    assert len(files) == len(list((tmp_path / "y" / "images").iterdir())) == done.images
    assert sum(f.read_text() == "" for f in files) == done.without > 0
