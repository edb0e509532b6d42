"""Real data in and out: round trips through BOP, LINEMOD's and clean-pvnet's
layouts written by the tests from the published format descriptions; malformed
files named with their entry."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import trimesh

from pvnet_data import open_dataset
from pvnet_data.errors import DatasetError
from pvnet_data import export_bop, export_clean_pvnet
from pvnet_data.formats.common import ImportSettings, resolve_image_format
from pvnet_data.formats.linemod import LINEMOD_K
from pvnet_data.formats.real import import_dataset, import_job
from pvnet_data.renderers import RendererFactory

from conftest import DEMO_MESH

FACTORY = RendererFactory("osmesa", 1)

pytestmark = pytest.mark.gl


SYMMETRY = {"discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}


@pytest.fixture(scope="module")
def ours(make_dataset, tmp_path_factory):
    root = make_dataset("io", renders={"count": 5, "viewpoints": {"distance_m": [0.3, 0.5], "center_jitter_px": 30}},
                        **{"objects.0.symmetries": SYMMETRY})
    return root, tmp_path_factory.mktemp("io-out")


def test_bop_round_trip(ours):
    root, tmp = ours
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


def test_bop_depth_clips_instead_of_wrapping(make_dataset, tmp_path):
    """BOP stores depth in uint16 steps of 0.1 mm: 65535 is 6.5535 m. An object
    centred 6.55 m away (a long lens keeps it large) has its front within the
    range and its back beyond it: the back must read 65535, not wrap around."""
    root = make_dataset("far", camera={"width": 160, "height": 120,
                                       "K": [[2000.0, 0, 80.3], [0, 2000.0, 60.6], [0, 0, 1]]},
                        renders={"count": 2, "viewpoints": {"distance_m": [6.55, 6.55], "center_jitter_px": 0}})
    out = export_bop(root, tmp_path / "bop", FACTORY, progress=False)
    limit = 65535 * 1e-4  # metres
    beyond = within = 0
    for s in open_dataset(root):
        d = cv2.imread(str(out / "train" / "000001" / "depth" / f"{s['index']:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert d.dtype == np.uint16 and d.shape == s["depth"].shape
        far, near = s["depth"] > limit, (s["depth"] > 0) & (s["depth"] <= limit)
        np.testing.assert_array_equal(d[far], 65535)  # clipped at the top of the range
        np.testing.assert_allclose(d[near], np.round(s["depth"][near] * 1e4), atol=1)  # 0.1 mm steps below it
        assert (d[s["depth"] == 0] == 0).all()
        beyond += int(far.sum())
        within += int(near.sum())
    assert beyond > 20 and within > 20, (beyond, within)  # both sides of the limit occur


def write_linemod(root, cls="cat", n=4):
    """LINEMOD as clean-pvnet ships it, from its description."""
    from pvnet_data.assets.models import load_model
    from pvnet_data.generation.sampling import pose_from_view
    from pvnet_data.renderers import create_renderer

    d = root / cls
    for sub in ("JPEGImages", "mask", "pose"):
        (d / sub).mkdir(parents=True)
    model = load_model(DEMO_MESH, "m", 6, cls)
    trimesh.Trimesh(model.vertices, model.faces, process=False).export(d / f"{cls}.ply")
    r = create_renderer("osmesa", 1)
    r.add_object(6, model.mesh)
    rng = np.random.default_rng(0)
    poses = []
    for i in range(n):
        v = rng.normal(size=3)
        R, t = pose_from_view(v / np.linalg.norm(v), rng.uniform(-90, 90), 0.5, model.info.center_3d, LINEMOD_K)
        out = r.render(6, R, t, LINEMOD_K, 640, 480, None)
        rgb = np.full((480, 640, 3), 90, np.uint8)
        rgb[out.mask] = 200
        cv2.imwrite(str(d / "JPEGImages" / f"{i:06d}.jpg"), rgb)
        cv2.imwrite(str(d / "mask" / f"{i:04d}.png"), out.mask.astype(np.uint8) * 255)
        np.save(d / "pose" / f"pose{i}.npy", np.concatenate([R, t[:, None]], 1))
        poses.append((R, t, out.mask))
    (d / "train.txt").write_text("".join(f"data/linemod/{cls}/JPEGImages/{i:06d}.jpg\n" for i in range(0, n, 2)))
    (d / "test.txt").write_text("".join(f"{i}\n" for i in range(1, n, 2)))
    r.close()
    return poses


def test_linemod_splits_are_kept_apart(tmp_path):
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


def test_imports_store_image_files_as_they_are(ours, tmp_path):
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
    root, _ = ours
    bop = export_bop(root, tmp_path / "bop", FACTORY, split="test", progress=False)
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


def test_clean_pvnet_export_and_custom_import(ours, tmp_path):
    root, _ = ours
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


def test_malformed_files_are_named(ours, tmp_path):
    root, _ = ours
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
