"""Exports that the reference tools read as they are: BOP (bop_toolkit) and
clean-pvnet (custom and LINEMOD layouts). Ground truth is computed another way:
ray casting through the pixel centres each format's convention puts, OpenCV's
projection, a hand-written PLY reader, HDF5 read directly."""

from __future__ import annotations

import json
import logging

import cv2
import h5py
import numpy as np
import pytest
import trimesh

from pvnet_data_app import cli
from pvnet_data import (DatasetError, OutputError, PvnetDataError, export_bop, export_clean_pvnet, export_linemod,
                        open_dataset)
from pvnet_data.assets.models import load_model
from pvnet_data.renderers import RendererFactory

from conftest import DEMO_MESH, LINEMOD_K, composite_changes
from raycast import raycast

pytestmark = pytest.mark.gl
FACTORY = RendererFactory("osmesa", 1)
# The same data set as test_import_export's (built once per session).
RENDERS = {"renders": {"count": 5, "viewpoints": {"distance_m": [0.3, 0.5], "center_jitter_px": 30}},
           "objects.0.symmetries": {"discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}}


@pytest.fixture(scope="module")
def renders(make_dataset):
    return make_dataset("io", **RENDERS)


@pytest.fixture(scope="module")
def composites(make_dataset):
    return make_dataset("comp", **composite_changes()) / "composites"


@pytest.fixture(scope="module")
def mesh():
    return load_model(DEMO_MESH, "m").mesh


@pytest.fixture(scope="module")
def bop_renders(renders, tmp_path_factory):
    return export_bop(renders, tmp_path_factory.mktemp("bop") / "r", FACTORY, split="test", progress=False)


@pytest.fixture(scope="module")
def bop_composites(composites, tmp_path_factory):
    return export_bop(composites, tmp_path_factory.mktemp("bop") / "c", FACTORY, progress=False)


def _json(path):
    return json.loads(path.read_text())


def _read_mask(path):
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED) > 0


# --- BOP ---------------------------------------------------------------------------

def test_bop_K_puts_pixel_centres_where_bops_renderer_samples(renders, bop_renders, mesh):
    """BOP's renderer samples pixel (u, v) at (u + 0.5, v + 0.5) of the K it reads:
    ray casting there with the exported K must give the exported (and our) masks."""
    ds = open_dataset(renders)
    cam = _json(bop_renders / "test" / "000001" / "scene_camera.json")
    for s in ds:
        K_file = np.reshape(cam[str(s["index"])]["cam_K"], (3, 3))
        np.testing.assert_allclose(K_file[:2, 2], s["K"][:2, 2] + 0.5, atol=1e-12)
        H, W = s["mask"].shape
        inst = s["instances"][0]
        hit, _ = raycast(mesh, inst["R"], inst["t"], K_file, W, H, x0=0.5, y0=0.5)
        exported = _read_mask(bop_renders / "test" / "000001" / "mask" / f"{s['index']:06d}_000000.png")
        assert np.count_nonzero(hit ^ exported) <= max(2, 0.002 * hit.sum())
        assert np.count_nonzero(exported ^ (s["mask"] == 1)) == 0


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


def test_boxes_are_bops_max_minus_min(renders, bop_renders):
    ds = open_dataset(renders)
    info = _json(bop_renders / "test" / "000001" / "scene_gt_info.json")
    for s in ds:
        ys, xs = np.nonzero(s["mask"] == 1)
        box = [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()]
        inst = s["instances"][0]
        assert list(inst["bbox_visib"]) == box  # the reader and the shards
        assert info[str(s["index"])][0]["bbox_visib"] == box  # the export
        if inst["visib_fract"] == 1.0:  # wholly in view: the whole silhouette's box is the same
            assert list(inst["bbox_obj"]) == box


def test_px_count_valid_counts_occluded_pixels_with_depth(composites, bop_composites):
    ds = open_dataset(composites)
    scene = bop_composites / "train" / "000001"
    info, differs = _json(scene / "scene_gt_info.json"), 0
    for s in ds:
        depth = cv2.imread(str(scene / "depth" / f"{s['index']:06d}.png"), cv2.IMREAD_UNCHANGED)
        for g, entry in enumerate(info[str(s["index"])]):
            full = _read_mask(scene / "mask" / f"{s['index']:06d}_{g:06d}.png")
            visib = _read_mask(scene / "mask_visib" / f"{s['index']:06d}_{g:06d}.png")
            assert entry["px_count_valid"] == np.count_nonzero(full & (depth > 0))
            assert entry["px_count_visib"] == np.count_nonzero(visib)
            assert not np.any(visib & ~full)
            differs += entry["px_count_valid"] != entry["px_count_visib"]
    assert differs > 0  # occluded instances: valid counts hidden pixels, visib does not


def test_bop_writes_models_eval_masks_targets_and_per_part_cameras(renders, bop_renders):
    ds = open_dataset(renders)
    for folder in ("models", "models_eval"):
        assert (bop_renders / folder / "models_info.json").is_file()
        assert (bop_renders / folder / "obj_000001.ply").is_file()
    gt = _json(bop_renders / "test" / "000001" / "scene_gt.json")
    t19 = _json(bop_renders / "test_targets_bop19.json")
    t24 = _json(bop_renders / "test_targets_bop24.json")
    assert sorted((t["im_id"], t["obj_id"], t["inst_count"]) for t in t19) == \
        sorted((int(im), 1, len(v)) for im, v in gt.items())
    assert sorted(t["im_id"] for t in t24) == sorted(int(im) for im in gt)
    assert len(list((bop_renders / "test" / "000001" / "mask").glob("*.png"))) == len(ds)
    cam, part = _json(bop_renders / "camera.json"), _json(bop_renders / "camera_renders.json")
    assert cam == part
    H, W = ds[0]["rgb"].shape[:2]
    assert (cam["width"], cam["height"]) == (W, H) and cam["cx"] == pytest.approx(ds[0]["K"][0, 2] + 0.5)


def test_bop_models_have_normals_and_colours_in_millimetres(renders, bop_renders, mesh):
    text = (bop_renders / "models" / "obj_000001.ply").read_bytes()
    header = text[:text.index(b"end_header")].decode()
    for prop in ("nx", "ny", "nz", "red", "green", "blue"):
        assert f" {prop}\n" in header
    m = trimesh.load(bop_renders / "models" / "obj_000001.ply", process=False)
    np.testing.assert_allclose(m.vertices, np.asarray(mesh.vertices) * 1000.0, atol=1e-3)
    colors = np.asarray(m.visual.vertex_colors)[:, :3]
    assert len(np.unique(colors, axis=0)) > 50  # sampled from the texture, not one grey
    normals = np.asarray(m.vertex_normals)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-3)


def test_occlusion_follows_depth_and_depth_is_the_visible_surface(composites, mesh):
    ds = open_dataset(composites)
    assert ds.manifest.parts["composites"].meta["occlusion"] == "depth"
    agree = total = 0
    for s in ds:
        H, W = s["mask"].shape
        z = np.full((len(s["instances"]), H, W), np.inf)
        for k, inst in enumerate(s["instances"]):
            hit, depth = raycast(mesh, inst["R"], inst["t"], inst["K"], W, H)
            z[k][hit] = depth[hit]
        nearest = np.where(np.isfinite(z.min(0)), z.argmin(0) + 1, 0)
        # Away from every silhouette's edge (where ray casting and rasterization may differ by a pixel):
        edge = np.zeros((H, W), bool)
        for k in range(len(s["instances"])):
            sil = np.isfinite(z[k]).astype(np.uint8)
            edge |= cv2.dilate(sil, np.ones((3, 3), np.uint8)) != cv2.erode(sil, np.ones((3, 3), np.uint8))
        inner = (s["mask"] > 0) & ~edge
        agree += np.count_nonzero(nearest[inner] == s["mask"][inner])
        total += np.count_nonzero(inner)
        zmin = z.min(0)
        ok = inner & np.isfinite(zmin)
        assert np.abs(s["depth"][ok] - zmin[ok]).max() < 1e-4, s["id"]
    assert agree >= 0.999 * total


def test_bop_mask_visib_agrees_with_true_visibility(composites, bop_composites):
    """BOP's depth test (15 mm) calls visible what touches within 15 mm; with
    occlusion by depth that is a thin rim at most."""
    ds = open_dataset(composites)
    scene = bop_composites / "train" / "000001"
    extra = total = 0
    for s in ds:
        for g in range(len(s["instances"])):
            visib = _read_mask(scene / "mask_visib" / f"{s['index']:06d}_{g:06d}.png")
            ours = s["mask"] == g + 1
            assert not np.any(ours & ~visib)  # all that we call visible, BOP calls visible
            extra += np.count_nonzero(visib & ~ours)
            total += np.count_nonzero(ours)
    assert extra <= 0.02 * total


def test_refused_export_leaves_nothing_and_out_is_never_mixed(make_dataset, renders, tmp_path):
    src = make_dataset("cut-src", renders={"count": 6, "viewpoints": {"distance_m": [0.3, 0.45]}})
    cut = make_dataset("cut", **composite_changes(count=3, instances=[1, 2], source=str(src / "renders"),
                                                  source_min_visib_fract=0.5, scale=[0.8, 1.2]))
    out = tmp_path / "refused"
    with pytest.raises(PvnetDataError, match="its own intrinsics"):
        export_bop(cut, out, FACTORY, progress=False)
    assert not out.exists() and not list(tmp_path.iterdir())
    out = tmp_path / "old"
    out.mkdir()
    (out / "stale.txt").write_text("the user's")
    for overwrite in (False, True):  # a folder pvnet-data did not write is never replaced
        with pytest.raises(OutputError, match=r"holds files pvnet-data did not write \(stale\.txt\)"):
            export_bop(renders, out, FACTORY, overwrite=overwrite, progress=False)
    assert [p.name for p in out.iterdir()] == ["stale.txt"]
    (out / "stale.txt").unlink()
    export_bop(renders, out, FACTORY, progress=False)
    with pytest.raises(OutputError, match="holds an earlier export; pass --overwrite"):
        export_bop(renders, out, FACTORY, progress=False)
    export_bop(renders, out, FACTORY, overwrite=True, progress=False)  # an export of ours: replaced whole
    assert (out / "train" / "000001" / "scene_gt.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old"]


@pytest.mark.parametrize("fmt", ["bop", "clean-pvnet"])
def test_a_failed_image_write_names_the_file_and_leaves_no_export(renders, tmp_path, monkeypatch, fmt):
    """cv2.imwrite only returns False (a full disk, say): the export stops,
    naming the file, and nothing of it is left, however many writes were under way."""
    real = cv2.imwrite

    def full_disk(path, image, params=()):
        return False if path.endswith("000003.png") or path.endswith("/3.png") else real(path, image, params)

    monkeypatch.setattr(cv2, "imwrite", full_disk)
    out = tmp_path / "out"
    with pytest.raises(DatasetError, match=r"(000003|/3)\.png.*cannot be written"):
        if fmt == "bop":
            export_bop(renders, out, FACTORY, progress=False)
        else:
            export_clean_pvnet(renders, out, progress=False)
    assert not list(tmp_path.iterdir())


def test_read_mask_is_the_samples_mask_without_its_images(composites):
    ds = open_dataset(composites)
    for i in range(len(ds)):
        mask, instances = ds.read_mask(i)
        s = ds[i]
        assert mask.shape == s["rgb"].shape[:2]
        assert np.array_equal(mask.full(), s["mask"])
        assert [(x["obj_id"], x["px_count_visib"]) for x in instances] == \
            [(x["obj_id"], x["px_count_visib"]) for x in s["instances"]]
        assert all(np.array_equal(a["R"], b["R"]) for a, b in zip(instances, s["instances"]))


def test_import_warns_and_counts_overlapping_masks(bop_composites, tmp_path, caplog):
    import shutil

    src = tmp_path / "bop"
    shutil.copytree(bop_composites, src)
    scene = src / "train" / "000001"
    gt = _json(scene / "scene_gt.json")
    im = next(k for k, v in gt.items() if len(v) >= 2)
    a, b = (scene / "mask_visib" / f"{int(im):06d}_{g:06d}.png" for g in (0, 1))
    first = _read_mask(a)
    cv2.imwrite(str(b), ((_read_mask(b) | first) * 255).astype(np.uint8))  # the second claims the first's pixels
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


# --- clean-pvnet ---------------------------------------------------------------------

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
    coco = _json(custom_export / "train.json")
    index = _json(custom_export / "index.json")["exported"]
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
        mask = _read_mask(custom_export / e["mask"])
        assert np.array_equal(mask, s["mask"] == e["instance"] + 1)


def test_custom_skips_images_with_several_instances_of_the_object(mixed, custom_export):
    ds = open_dataset(mixed)
    index = _json(custom_export / "index.json")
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


def test_symmetries_are_exported(make_dataset, tmp_path):
    sym = {"discrete": [[-1, 0, 0, 0.01, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]], "continuous": []}
    root = make_dataset("sym", **{**RENDERS, "objects.0.symmetries": sym, "objects.0.symmetric": True})
    bop = export_bop(root, tmp_path / "b", FACTORY, progress=False)
    info = _json(bop / "models" / "models_info.json")["1"]
    np.testing.assert_allclose(info["symmetries_discrete"][0], np.multiply(sym["discrete"][0],
                               [1, 1, 1, 1000, 1, 1, 1, 1000, 1, 1, 1, 1000, 1, 1, 1, 1]))
    custom = _json(export_clean_pvnet(root, tmp_path / "c", progress=False) / "symmetry.json")
    assert custom["symmetric"] is True
    np.testing.assert_allclose(custom["symmetries_discrete"][0], sym["discrete"][0])
