"""BOP in (pvnet_data.formats.bop): what our BOP export writes comes back the
same (poses, K, masks, keypoints, depth in 0.1 mm steps, symmetries), the
pixel conventions invert each other, and masks that overlap are counted and
warned of, the earlier instance keeping its pixels."""

from __future__ import annotations

import json
import logging
import shutil

import cv2
import numpy as np
import pytest

from pvnet_data_app import cli
from pvnet_data import export_bop, open_dataset
from pvnet_data.formats.common import ImportSettings
from pvnet_data.formats.real import import_dataset
from pvnet_data.renderers import RendererFactory

from formats.conftest import read_json, read_mask

pytestmark = pytest.mark.gl
FACTORY = RendererFactory("osmesa", 1)


def test_bop_round_trip(renders, tmp_path):
    root, tmp = renders, tmp_path
    bop = export_bop(root, tmp / "bop", FACTORY, split="test", progress=False)
    info = json.loads((bop / "models" / "models_info.json").read_text())["1"]
    a = open_dataset(root)
    assert info["diameter"] == pytest.approx(a.objects[1]["diameter"] * 1000)
    assert np.asarray(info["symmetries_discrete"]).shape == (1, 16)
    gt = json.loads((bop / "test" / "000001" / "scene_gt.json").read_text())
    assert len(gt) == 5 and "cam_t_m2c" in gt["0"][0]
    back = import_dataset(ImportSettings("bop", bop, tmp / "back", split="test"), FACTORY, progress=False)
    b = open_dataset(back)
    assert len(b) == len(a)
    for sa, sb in zip(a, b):
        assert sb["kind"] == "real"
        ia, ib = sa["instances"][0], sb["instances"][0]
        np.testing.assert_allclose(ib["R"], ia["R"], atol=1e-12)
        np.testing.assert_allclose(ib["t"], ia["t"], atol=1e-12)
        np.testing.assert_allclose(sb["K"], sa["K"])
        np.testing.assert_array_equal(sb["mask"], sa["mask"])
        np.testing.assert_allclose(ib["keypoints_2d"], ia["keypoints_2d"], atol=1e-6)  # the same model, keypoints
        assert ib["px_count_all"] == ia["px_count_all"] and ib["visib_fract"] == pytest.approx(ia["visib_fract"])
        np.testing.assert_allclose(sb["depth"], sa["depth"], atol=1e-4 + 1e-9)  # 0.1 mm depth steps
        assert np.abs(sb["rgb"].astype(int) - sa["rgb"]).max() <= 0  # png: lossless
    assert b.objects[1]["symmetric"] and len(b.objects[1]["symmetries_discrete"]) == 1


def test_bop_round_trip_inverts_the_convention(bop_renders, renders, tmp_path):
    ours = open_dataset(renders)
    back = open_dataset(cli_import(bop_renders, tmp_path / "back", "corner") / "test")
    as_is = open_dataset(cli_import(bop_renders, tmp_path / "as-is", "opencv") / "test")
    for a, b, c in zip(ours, back, as_is):
        np.testing.assert_allclose(b["K"], a["K"], atol=1e-12)
        np.testing.assert_allclose(c["K"][:2, 2], a["K"][:2, 2] + 0.5, atol=1e-12)
        assert np.array_equal(b["mask"] > 0, a["mask"] > 0)
        np.testing.assert_allclose(b["instances"][0]["keypoints_2d"], a["instances"][0]["keypoints_2d"], atol=1e-9)


def cli_import(src, out, convention):
    rc = cli.main(["import", "bop", str(src), "--split", "test", "--out", str(out), "--workers", "1", "--quiet",
                   "--gl", "osmesa", "--pixel-convention", convention])
    assert rc == 0
    return out


def test_import_warns_and_counts_overlapping_masks(bop_composites, tmp_path, caplog):
    src = tmp_path / "bop"
    shutil.copytree(bop_composites, src)
    scene = src / "train" / "000001"
    gt = read_json(scene / "scene_gt.json")
    im = next(k for k, v in gt.items() if len(v) >= 2)
    a, b = (scene / "mask_visib" / f"{int(im):06d}_{g:06d}.png" for g in (0, 1))
    first = read_mask(a)
    cv2.imwrite(str(b), ((read_mask(b) | first) * 255).astype(np.uint8))  # the second claims the first's pixels
    with caplog.at_level(logging.WARNING):
        rc = cli.main(["import", "bop", str(src), "--split", "train", "--out", str(tmp_path / "in"), "--workers", "1",
                       "--quiet", "--gl", "osmesa"])
    assert rc == 0
    ds = open_dataset(tmp_path / "in" / "train")
    counts = [x["params"]["mask_visib_overlap_px"] for x in ds]
    total = sum(counts)
    assert any(f"in {sum(c > 0 for c in counts)} of {len(ds)} images" in r.message and f"({total} pixels" in r.message
               for r in caplog.records if "overlap" in r.message)
    s = next(x for x in ds if x["params"]["source"].endswith(f"{int(im):06d}"))
    assert s["params"]["mask_visib_overlap_px"] >= first.sum()  # and BOP's 15 mm rule may add touching rims
    assert np.array_equal(s["mask"] == 1, first)  # the earlier instance keeps its pixels
