"""The import job (pvnet_data.formats.real): colour files already in the shards'
format stored byte for byte, ``auto`` resolved before the resume key is made,
and malformed files named with their entry. (Each layout's own round trips:
test_bop.py, test_linemod.py.)"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from pvnet_data import open_dataset
from pvnet_data.errors import DatasetError
from pvnet_data import export_bop
from pvnet_data.formats.common import ImportSettings, resolve_image_format
from pvnet_data.formats.real import import_dataset, import_job
from pvnet_data.renderers import RendererFactory

FACTORY = RendererFactory("osmesa", 1)

pytestmark = pytest.mark.gl


def test_imports_store_image_files_as_they_are(renders, write_linemod, tmp_path):
    """A colour file already in the shards' format is stored byte for byte
    (never decoded and encoded again); ``auto`` keeps JPEG sources as JPEG."""
    write_linemod(tmp_path / "linemod", n=2)
    files = [tmp_path / "linemod" / "cat" / "JPEGImages" / "000000.jpg"]
    for fmt, verbatim in (("auto", True), ("jpg", True), ("png", False)):
        ds = open_dataset(import_dataset(ImportSettings("linemod", tmp_path / "linemod", tmp_path / fmt,
                                                        split="train", image_format=fmt), FACTORY, progress=False))
        data, stored = ds.encoded_rgb(0)
        assert stored == ("png" if fmt == "png" else "jpg")
        assert (data == files[0].read_bytes()) is verbatim
        assert np.array_equal(ds[0]["rgb"], cv2.imread(str(files[0]))[..., ::-1])  # the file's pixels either way
    bop = export_bop(renders, tmp_path / "bop", FACTORY, split="test", progress=False)
    back = open_dataset(import_dataset(ImportSettings("bop", bop, tmp_path / "bop-back", split="test"), FACTORY,
                                       progress=False))
    for i in range(len(back)):
        assert back.encoded_rgb(i) == ((bop / "test" / "000001" / "rgb" / f"{i:06d}.png").read_bytes(), "png")
    # auto resolves before the resume key is made: an import begun as png resumes under auto.
    key = {fmt: import_job(ImportSettings("bop", bop, tmp_path / "k", split="test", image_format=fmt)).digest
           for fmt in ("auto", "png", "jpg")}
    assert key["auto"] == key["png"] != key["jpg"]
    assert resolve_image_format("auto", {".jpg", ".JPEG"}) == "jpg"
    assert resolve_image_format("auto", {".jpg", ".png"}) == "png"  # one PNG: lossless for all
    assert resolve_image_format("auto", set()) == "png" and resolve_image_format("jpg", {".png"}) == "jpg"


def test_malformed_files_are_named(renders, tmp_path):
    root = renders
    bop = export_bop(root, tmp_path / "bop", FACTORY, split="test", progress=False)
    scene = bop / "test" / "000001"
    gt = json.loads((scene / "scene_gt.json").read_text())
    del gt["2"][0]["cam_R_m2c"]
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    with pytest.raises(DatasetError, match=r"scene_gt.json: entry 2\[0\]: missing 'cam_R_m2c'"):
        import_dataset(ImportSettings("bop", bop, tmp_path / "x", split="test"), FACTORY, progress=False)
    gt["2"][0]["cam_R_m2c"] = [1, 0, 0, 0, 1, 0]
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    with pytest.raises(DatasetError, match=r"entry 2\[0\]: cam_R_m2c has 6 numbers, expected 9"):
        import_dataset(ImportSettings("bop", bop, tmp_path / "y", split="test"), FACTORY, progress=False,
                       overwrite=True)
    gt["2"][0]["cam_R_m2c"] = np.eye(3).ravel().tolist()
    (scene / "scene_gt.json").write_text(json.dumps(gt))
    (scene / "rgb" / "000003.png").write_bytes(b"not an image")
    with pytest.raises(DatasetError, match=r"rgb/000003.png: cannot read this image"):
        import_dataset(ImportSettings("bop", bop, tmp_path / "z", split="test"), FACTORY, progress=False)
    (bop / "models" / "models_info.json").write_text("{ broken")
    with pytest.raises(DatasetError, match=r"models_info.json: not valid JSON"):
        import_dataset(ImportSettings("bop", bop, tmp_path / "w", split="test"), FACTORY, progress=False)
