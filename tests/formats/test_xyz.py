"""Object coordinates (``export --format bop --xyz``: GDRNPP's xyz_crop and
fps_points.pkl; BOP-webdataset's KEY.xyz.npz; formats.xyz in Python) against
ground truth made another way: Embree's ray casting through the pixel
centres (tests/raycast.py), the export's own mask PNGs, OpenCV's projection."""

from __future__ import annotations

import json
import pickle
import shutil
import tarfile

import cv2
import numpy as np
import pytest
import trimesh

from pvnet_data import PvnetDataError, export_bop, open_dataset
from pvnet_data.assets.models import load_model
from pvnet_data.formats.bop_export import FPS_COUNTS, xyz_crop
from pvnet_data.formats.bop_webdataset import export_bop_webdataset, read_xyz_npz
from pvnet_data.formats.xyz import object_coordinates
from pvnet_data.geometry import raycast_object_coordinates
from pvnet_data.placed import Placed
from pvnet_data.renderers import RendererFactory

from conftest import DEMO_MESH, composite_changes
from raycast import raycast

pytestmark = pytest.mark.gl
FACTORY = RendererFactory("osmesa", 1)
DATA = composite_changes(count=3, instances=[2, 3])


@pytest.fixture(scope="module")
def data(make_dataset):
    return make_dataset("xyz", **DATA)


@pytest.fixture(scope="module")
def bop(data, tmp_path_factory):
    return export_bop(data, tmp_path_factory.mktemp("xyz") / "b", FACTORY, xyz=True, progress=False)


@pytest.fixture(scope="module")
def mesh():
    return load_model(DEMO_MESH, "m").mesh


def _float16_slack(values):
    """Half the float16 spacing at ``values``: how far storing them moved them."""
    return np.spacing(np.abs(values).astype(np.float16)).astype(np.float64) / 2


def test_xyz_crops_are_the_surface_points_at_the_pixel_centres(data, bop, mesh):
    ds = open_dataset(data)
    checked = edge = 0
    for i in range(len(ds)):
        s = ds[i]
        H, W = s["rgb"].shape[:2]
        for g, inst in enumerate(s["instances"]):
            rec = pickle.loads((bop / "train" / "xyz_crop" / "000001" / f"{i:06d}_{g:06d}-xyz.pkl").read_bytes())
            x1, y1, x2, y2 = rec["xyxy"]
            crop = rec["xyz_crop"]
            assert crop.dtype == np.float16 and crop.shape == (y2 - y1 + 1, x2 - x1 + 1, 3)
            whole = cv2.imread(str(bop / "train" / "000001" / "mask" / f"{i:06d}_{g:06d}.png"), 0) > 0
            on = np.zeros((H, W), bool)
            on[y1:y2 + 1, x1:x2 + 1] = np.any(crop != 0, axis=2)
            assert np.array_equal(on, whole)  # exactly the whole mask, and the box its inclusive tight box
            assert on[y1].any() and on[y2].any() and on[:, x1].any() and on[:, x2].any()
            vv, uu = np.nonzero(on)
            pts = crop[vv - y1, uu - x1].astype(np.float64)
            slack = np.linalg.norm(_float16_slack(crop[vv - y1, uu - x1]), axis=1)
            cam = pts @ inst["R"].T + inst["t"]
            proj = cam @ inst["K"].T
            px = np.hypot(proj[:, 0] / proj[:, 2] - uu, proj[:, 1] / proj[:, 2] - vv)
            px_slack = slack * inst["K"][0, 0] / cam[:, 2]
            assert np.all(px <= 0.01 + 2 * px_slack)
            hit, z = raycast(mesh, inst["R"], inst["t"], inst["K"], W, H)
            both = hit[vv, uu]
            assert np.all(np.abs(cam[both, 2] - z[vv, uu][both]) <= 1e-4 + slack[both])  # the ray's own point
            edge += int(np.count_nonzero(hit != whole))
            if (~both).any():  # a pixel the ray missed, at the silhouette's edge: still on the surface
                d = np.abs(trimesh.proximity.signed_distance(mesh, pts[~both]))
                assert np.all(d <= 1e-4 + slack[~both])
            checked += len(vv)
    assert checked > 2000 and edge <= 0.01 * checked


def test_an_instance_out_of_view_is_zeros_over_the_full_frame():
    rec = xyz_crop(Placed(np.zeros((1, 1), np.float32), 0, 0, (30, 40)), np.eye(3), np.eye(3), np.ones(3), 40, 30)
    assert rec["xyxy"] == [0, 0, 39, 29] and rec["xyz_crop"].shape == (30, 40, 3)
    assert rec["xyz_crop"].dtype == np.float16 and not rec["xyz_crop"].any()


def test_fps_points_are_our_surface_fps_in_metres_centre_last(data, bop, mesh):
    fps = pickle.loads((bop / "models" / "fps_points.pkl").read_bytes())
    info = open_dataset(data).objects[1]
    assert list(fps) == ["1"] and sorted(fps["1"]) == sorted(f"fps{n}_and_center" for n in FPS_COUNTS)
    for n in FPS_COUNTS:
        pts = fps["1"][f"fps{n}_and_center"]
        assert pts.shape == (n + 1, 3)
        assert np.allclose(pts[-1], info["center_3d"], atol=1e-6)
        assert np.all(np.abs(trimesh.proximity.signed_distance(mesh, pts[:-1])) <= 1e-4)
        assert len(np.unique(pts.round(6), axis=0)) == n + 1
    assert np.allclose(fps["1"]["fps8_and_center"], info["keypoints_3d"], atol=1e-6)  # the data set's own keypoints
    assert (bop / "models_eval" / "fps_points.pkl").is_file()


def test_numpy_ray_casting_agrees_with_embree(data, mesh):
    s = open_dataset(data)[0]
    H, W = s["rgb"].shape[:2]
    for inst in s["instances"]:
        hit, xyz = raycast_object_coordinates(mesh.vertices, mesh.faces, inst["K"], inst["R"], inst["t"], W, H)
        ref_hit, ref_z = raycast(mesh, inst["R"], inst["t"], inst["K"], W, H)
        assert np.count_nonzero(hit != ref_hit) <= 0.005 * ref_hit.sum()
        both = hit & ref_hit
        z = (xyz[both] @ inst["R"].T + inst["t"])[:, 2]
        assert np.abs(z - ref_z[both]).max() < 1e-6
        assert not xyz[~hit].any()


def test_python_maps_match_the_export(data, bop):
    ds = open_dataset(data)
    for i in range(len(ds)):
        for g in range(len(ds[i]["instances"])):
            hit, xyz = object_coordinates(ds, i, g)
            rec = pickle.loads((bop / "train" / "xyz_crop" / "000001" / f"{i:06d}_{g:06d}-xyz.pkl").read_bytes())
            x1, y1, x2, y2 = rec["xyxy"]
            full = np.zeros(xyz.shape, np.float64)
            full[y1:y2 + 1, x1:x2 + 1] = rec["xyz_crop"]
            on = np.any(full != 0, axis=2)
            assert np.count_nonzero(on != hit) <= 0.01 * hit.sum() + 4
            both = on & hit
            assert np.all(np.abs(full[both] - xyz[both]) <= 1e-4 + _float16_slack(full[both]))
    with pytest.raises(IndexError, match="instances, not an instance 9"):
        object_coordinates(ds, 0, 9)


def test_webdataset_carries_the_same_maps(data, bop, tmp_path):
    out = export_bop_webdataset(data, tmp_path / "w", FACTORY, xyz=True, progress=False)
    with tarfile.open(out / "shard-000000.tar") as tar:
        npz = {m.name.split(".")[0]: tar.extractfile(m).read() for m in tar.getmembers() if m.name.endswith(".xyz.npz")}
    assert len(npz) == len(open_dataset(data))
    for key, data_ in npz.items():
        scene, im = key.split("_")
        for g, rec in enumerate(read_xyz_npz(data_)):
            ref = pickle.loads((bop / "train" / "xyz_crop" / scene / f"{im}_{g:06d}-xyz.pkl").read_bytes())
            assert rec["xyxy"] == ref["xyxy"] and np.array_equal(rec["xyz_crop"], ref["xyz_crop"])
    assert (out / "models" / "fps_points.pkl").read_bytes() == (bop / "models" / "fps_points.pkl").read_bytes()


def test_xyz_without_the_models_is_refused_naming_the_option(data, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(data, copy)
    for ply in (copy / "models").glob("*.ply"):
        ply.unlink()
    with pytest.raises(PvnetDataError, match="--xyz needs each object's model"):
        export_bop(copy, tmp_path / "out", FACTORY, xyz=True, progress=False)
    assert not (tmp_path / "out").exists()
    assert json.loads((data / "dataset.json").read_text())  # the source untouched
