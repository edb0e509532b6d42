"""The stored renders are exact: masks, depth and keypoints agree with ground truth
made without OpenGL (ray casting through pixel centres, OpenCV projection)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import scipy.ndimage as ndi
import trimesh

from pvnet_data import open_dataset
from pvnet_data.assets.models import load_model

from conftest import DEMO_MESH, DEMO_OBJECT
from raycast import raycast

pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def dataset(make_dataset, tmp_path_factory):
    # Larger images and a ply model in millimetres beside the textured obj.
    ply = tmp_path_factory.mktemp("exact-model") / "blob_mm.ply"
    blob = trimesh.creation.icosphere(subdivisions=4, radius=40.0)
    blob.vertices *= [1.0, 0.7, 0.5]
    blob.visual.vertex_colors = np.tile([200, 120, 40, 255], (len(blob.vertices), 1))
    blob.export(ply)
    root = make_dataset("exact",
                        camera={"width": 320, "height": 240, "K": [[286.2, 0, 160.6], [0, 286.8, 121.0], [0, 0, 1]]},
                        objects=[DEMO_OBJECT, {"id": 2, "name": "blob", "mesh": str(ply), "units": "mm"}],
                        renders={"count": 6, "viewpoints": {"distance_m": [0.25, 0.5], "center_jitter_px": 120}})
    return open_dataset(root), {1: load_model(DEMO_MESH, "m").mesh, 2: load_model(ply, "mm").mesh}


def test_mask_matches_raycast_silhouette(dataset):
    ds, meshes = dataset
    offsets = []
    for s in ds:
        inst = s["instances"][0]
        H, W = s["mask"].shape
        hit, _ = raycast(meshes[inst["obj_id"]], inst["R"], inst["t"], inst["K"], W, H)
        mask = s["mask"] == 1
        assert mask.sum() > 200
        disagree = np.count_nonzero(hit ^ mask)
        assert disagree <= max(2, 0.002 * hit.sum()), (s["id"], disagree, hit.sum())
        ys, xs = np.nonzero(mask)
        gy, gx = np.nonzero(hit)
        offsets.append([xs.mean() - gx.mean(), ys.mean() - gy.mean()])
    offsets = np.array(offsets)
    # Well under a pixel, and no systematic shift (half a pixel would show here).
    assert np.abs(offsets).max() < 0.05, offsets
    assert np.abs(offsets.mean(axis=0)).max() < 0.02, offsets.mean(axis=0)


def test_depth_matches_raycast(dataset):
    ds, meshes = dataset
    rng = np.random.default_rng(0)
    for s in ds:
        inst = s["instances"][0]
        H, W = s["depth"].shape
        hit, z = raycast(meshes[inst["obj_id"]], inst["R"], inst["t"], inst["K"], W, H)
        both = ndi.binary_erosion(hit & (s["mask"] == 1), iterations=2)  # away from silhouette edges
        ys, xs = np.nonzero(both)
        pick = rng.choice(len(xs), size=min(400, len(xs)), replace=False)
        err = np.abs(s["depth"][ys[pick], xs[pick]] - z[ys[pick], xs[pick]])
        assert err.max() < 1e-4, (s["id"], err.max())  # 0.1 mm
        assert np.all(s["depth"][~s["mask"].astype(bool)] == 0)


def test_keypoints_and_annotations_agree_with_projection(dataset):
    ds, _ = dataset
    for s in ds:
        inst = s["instances"][0]
        kp3 = ds.objects[inst["obj_id"]]["keypoints_3d"]
        expected, _ = cv2.projectPoints(kp3, cv2.Rodrigues(inst["R"])[0], inst["t"], inst["K"], None)
        np.testing.assert_allclose(inst["keypoints_2d"], expected.reshape(-1, 2), atol=1e-6)
        np.testing.assert_array_equal(inst["K"], s["K"])
        mask = s["mask"] == 1
        assert inst["px_count_visib"] == mask.sum()
        ys, xs = np.nonzero(mask)
        np.testing.assert_array_equal(inst["bbox_visib"], [xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()])  # as BOP defines it
        assert 0 < inst["visib_fract"] <= 1


def test_whole_silhouette_counts_pixels_outside_the_image(dataset):
    ds, meshes = dataset
    clipped = [s for s in ds if s["instances"][0]["visib_fract"] < 1]
    assert clipped, "the fixture's centre jitter should push some objects over the image border"
    for s in clipped:
        inst = s["instances"][0]
        H, W = s["mask"].shape
        x0, y0 = -W, -H  # a window three times the image in each direction
        hit, _ = raycast(meshes[inst["obj_id"]], inst["R"], inst["t"], inst["K"], 3 * W, 3 * H, x0, y0)
        assert abs(inst["px_count_all"] - hit.sum()) <= max(2, 0.002 * hit.sum())
        ys, xs = np.nonzero(hit)
        box = [xs.min() + x0, ys.min() + y0, xs.max() - xs.min(), ys.max() - ys.min()]
        assert np.abs(np.subtract(inst["bbox_obj"], box)).max() <= 1
        assert inst["visib_fract"] == pytest.approx(inst["px_count_visib"] / inst["px_count_all"])


def test_render_looks_like_a_render(dataset):
    ds, _ = dataset
    s = ds[0]
    obj = s["rgb"][s["mask"] == 1].astype(float)
    assert obj.std() > 5  # shaded and textured, not a flat fill
    assert s["rgb"].dtype == np.uint8 and s["rgb"].shape == s["mask"].shape + (3,)
