"""The BOP export (pvnet_data.formats.bop_export), as bop_toolkit reads it, and
what every export shares (refusals, failed writes, symmetries; clean-pvnet's
own layouts are test_linemod.py's). Ground truth is computed another way:
ray casting through the pixel centres each format's convention puts, OpenCV's
projection, a hand-written PLY reader, HDF5 read directly."""

from __future__ import annotations


import cv2
import numpy as np
import pytest
import trimesh

from pvnet_data import DatasetError, OutputError, PvnetDataError, export_bop, export_clean_pvnet, open_dataset
from pvnet_data.renderers import RendererFactory

from conftest import composite_changes
from formats.conftest import RENDERS, read_json, read_mask
from raycast import raycast

pytestmark = pytest.mark.gl
FACTORY = RendererFactory("osmesa", 1)


# --- BOP ---------------------------------------------------------------------------


def test_bop_K_puts_pixel_centres_where_bops_renderer_samples(renders, bop_renders, mesh):
    """BOP's renderer samples pixel (u, v) at (u + 0.5, v + 0.5) of the K it reads:
    ray casting there with the exported K must give the exported (and our) masks."""
    ds = open_dataset(renders)
    cam = read_json(bop_renders / "test" / "000001" / "scene_camera.json")
    for s in ds:
        K_file = np.reshape(cam[str(s["index"])]["cam_K"], (3, 3))
        np.testing.assert_allclose(K_file[:2, 2], s["K"][:2, 2] + 0.5, atol=1e-12)
        H, W = s["mask"].shape
        inst = s["instances"][0]
        hit, _ = raycast(mesh, inst["R"], inst["t"], K_file, W, H, x0=0.5, y0=0.5)
        exported = read_mask(bop_renders / "test" / "000001" / "mask" / f"{s['index']:06d}_000000.png")
        assert np.count_nonzero(hit ^ exported) <= max(2, 0.002 * hit.sum())
        assert np.count_nonzero(exported ^ (s["mask"] == 1)) == 0


def test_boxes_are_bops_max_minus_min(renders, bop_renders):
    ds = open_dataset(renders)
    info = read_json(bop_renders / "test" / "000001" / "scene_gt_info.json")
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
    info, differs = read_json(scene / "scene_gt_info.json"), 0
    for s in ds:
        depth = cv2.imread(str(scene / "depth" / f"{s['index']:06d}.png"), cv2.IMREAD_UNCHANGED)
        for g, entry in enumerate(info[str(s["index"])]):
            full = read_mask(scene / "mask" / f"{s['index']:06d}_{g:06d}.png")
            visib = read_mask(scene / "mask_visib" / f"{s['index']:06d}_{g:06d}.png")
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
    gt = read_json(bop_renders / "test" / "000001" / "scene_gt.json")
    t19 = read_json(bop_renders / "test_targets_bop19.json")
    t24 = read_json(bop_renders / "test_targets_bop24.json")
    assert sorted((t["im_id"], t["obj_id"], t["inst_count"]) for t in t19) == \
        sorted((int(im), 1, len(v)) for im, v in gt.items())
    assert sorted(t["im_id"] for t in t24) == sorted(int(im) for im in gt)
    assert len(list((bop_renders / "test" / "000001" / "mask").glob("*.png"))) == len(ds)
    cam, part = read_json(bop_renders / "camera.json"), read_json(bop_renders / "camera_renders.json")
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
            visib = read_mask(scene / "mask_visib" / f"{s['index']:06d}_{g:06d}.png")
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


def test_symmetries_are_exported(make_dataset, tmp_path):
    sym = {"discrete": [[-1, 0, 0, 0.01, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]], "continuous": []}
    root = make_dataset("sym", **{**RENDERS, "objects.0.symmetries": sym, "objects.0.symmetric": True})
    bop = export_bop(root, tmp_path / "b", FACTORY, progress=False)
    info = read_json(bop / "models" / "models_info.json")["1"]
    np.testing.assert_allclose(info["symmetries_discrete"][0], np.multiply(sym["discrete"][0],
                               [1, 1, 1, 1000, 1, 1, 1, 1000, 1, 1, 1, 1000, 1, 1, 1, 1]))
    custom = read_json(export_clean_pvnet(root, tmp_path / "c", progress=False) / "symmetry.json")
    assert custom["symmetric"] is True
    np.testing.assert_allclose(custom["symmetries_discrete"][0], sym["discrete"][0])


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
