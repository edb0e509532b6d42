"""The speed paths change no output byte, and the lighter shading changes only
colours: procedural backgrounds, Poisson cloning in the instance's window, the
pruned exact diameter, reused light nodes, and ``renders.shading: phong``."""

from __future__ import annotations


import cv2
import numpy as np
import pytest
from conftest import tiny_spec_dict

from pvnet_data.assets.models import exact_diameter, hull_points
from pvnet_data.assets.synthetic import procedural_background
from pvnet_data.generation import blending
from pvnet_data.spec import parse_spec, spec_hash

def test_procedural_backgrounds_are_reproducible_textured_bgr_buffers():
    # Whether the pixels stay those of an earlier release is the hand-run byte check's
    # (docs/reliability.md), not the suite's: CPUs and OpenCV releases change them.
    for i in range(5):
        for w, hh in ((640, 480), (160, 120), (101, 77)):
            image = procedural_background(np.random.default_rng(i), w, hh)
            assert image.shape == (hh, w, 3) and image.dtype == np.uint8
            assert image[..., ::-1].flags.c_contiguous  # an RGB view of a BGR buffer: no copy to encode
            again = procedural_background(np.random.default_rng(i), w, hh)
            assert np.array_equal(image, again)  # the same draw, the same pixels
            assert image.reshape(-1, 3).std(axis=0).max() > 5  # textured, not a flat fill
        other = procedural_background(np.random.default_rng(i + 100), 160, 120)
        assert not np.array_equal(other, procedural_background(np.random.default_rng(i), 160, 120))


def _poisson_whole_canvas(canvas, rgb, silhouette, x, y):
    """The reference: clone into the whole canvas padded by reflection (as before)."""
    h, w = silhouette.shape
    border = blending.PAD + 2
    src = np.zeros((h + 2 * border, w + 2 * border, 3), np.uint8)
    src[border:border + h, border:border + w] = rgb
    mask = np.zeros(src.shape[:2], np.uint8)
    mask[border:border + h, border:border + w] = silhouette.astype(np.uint8) * 255
    mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))
    bx, by, bw, bh = cv2.boundingRect(mask)
    pad = max(h, w) + 2 * border
    dst = cv2.copyMakeBorder(canvas, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    X, Y = x - border + bx + pad, y - border + by + pad
    out = cv2.seamlessClone(src, dst, mask, (X + bw // 2, Y + bh // 2), cv2.NORMAL_CLONE)
    canvas[:] = out[pad:pad + canvas.shape[0], pad:pad + canvas.shape[1]]


def test_poisson_in_the_window_equals_the_whole_canvas():
    rng = np.random.default_rng(3)
    H, W = 120, 160
    for k in range(40):
        canvas = cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3), dtype=np.uint8), (5, 5), 2.0)
        h, w = int(rng.integers(3, 100)), int(rng.integers(3, 140))
        x, y = int(rng.integers(0, W - w + 1)), int(rng.integers(0, H - h + 1))
        if k % 3 == 0:
            x = 0 if k % 2 else W - w  # against the border: reflected context
        if k % 4 == 0:
            y = 0 if k % 2 else H - h
        yy, xx = np.mgrid[0:h, 0:w]
        sil = ((yy - h / 2) / (h / 2)) ** 2 + ((xx - w / 2) / (w / 2)) ** 2 < rng.uniform(0.3, 1.2)
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        a, b = canvas.copy(), canvas.copy()
        _poisson_whole_canvas(a, rgb, sil, x, y)
        blending._poisson(b, rgb, sil, x, y)
        assert np.array_equal(a, b), k


def test_exact_diameter_equals_the_full_search():
    rng = np.random.default_rng(5)
    for k in range(60):
        pts = rng.normal(size=(int(rng.integers(2, 1500)), 3)) * rng.uniform(0.01, 1.0, 3)
        if k % 5 == 0:
            pts[:, 2] = 0.0  # flat
        if k % 7 == 0:
            pts = np.round(pts, 1)  # ties and duplicates
        hull = hull_points(pts)
        full = np.sqrt(max(float((((hull[:, None, :] - hull[None, :, :]) ** 2).sum(-1)).max()), 0.0))
        assert exact_diameter(pts) == full


def test_default_shading_leaves_specs_and_hashes_unchanged(tmp_path):
    plain = tiny_spec_dict(tmp_path / "out")
    explicit = tiny_spec_dict(tmp_path / "out", **{"renders.shading": "pbr"})
    phong = tiny_spec_dict(tmp_path / "out", **{"renders.shading": "phong"})
    a, b, c = (parse_spec(d, None) for d in (plain, explicit, phong))
    assert a.renders.shading == b.renders.shading == "pbr" and c.renders.shading == "phong"
    assert a.to_dict()["renders"]["shading"] == "pbr" and a.to_dict() == b.to_dict()
    assert c.to_dict()["renders"]["shading"] == "phong"
    assets = {"obj_1": "x"}
    assert spec_hash(a, assets) == spec_hash(b, assets) != spec_hash(c, assets)
    assert parse_spec(c.to_dict(), None).renders.shading == "phong"  # the manifest's spec reads back


@pytest.mark.gl
def test_phong_changes_colours_only(make_dataset):
    from pvnet_data import open_dataset

    pbr = open_dataset(make_dataset("pbr"))
    phong_root = make_dataset("phong", **{"renders.shading": "phong"})
    phong = open_dataset(phong_root)
    assert phong.manifest.spec["renders"]["shading"] == "phong"
    assert pbr.manifest.spec["renders"]["shading"] == "pbr"
    assert pbr.manifest.spec_hash != phong.manifest.spec_hash
    differs = 0
    for a, b in zip(pbr, phong):
        assert np.array_equal(a["mask"], b["mask"])
        assert np.array_equal(a["depth"], b["depth"])
        for ia, ib in zip(a["instances"], b["instances"]):
            for key in ("px_count_all", "px_count_visib", "bbox_obj", "bbox_visib", "keypoints_visible"):
                assert np.array_equal(ia[key], ib[key]), key
        m = a["mask"] > 0
        differs += int(np.any(a["rgb"][m] != b["rgb"][m]))
        assert np.array_equal(a["rgb"][~m], b["rgb"][~m])  # the background is untouched
    assert differs == len(pbr)


@pytest.mark.gl
def test_reused_light_nodes_render_as_fresh_ones():
    from conftest import DEMO_MESH, REPO

    from pvnet_data.assets.models import load_model
    from pvnet_data.generation.sampling import sample_lighting, sample_view
    from pvnet_data.spec import load_spec
    from renderers import create_renderer

    spec = load_spec(REPO / "recipes" / "demo.yaml")
    model = load_model(DEMO_MESH, "m")
    K = np.asarray(spec.camera.K)
    rng = np.random.default_rng(1)
    view = sample_view(rng, spec.renders.viewpoints, model.info.center_3d, K)
    R, t = view.R_cam_from_obj, view.t_cam_from_obj
    lights = [sample_lighting(rng, spec.renders.lighting.model_copy(update={"count": (n, n)}),
                              R @ model.info.center_3d + t) for n in (2, 1, 2, 0, 1)]
    reused = create_renderer("osmesa")
    reused.add_object(1, model.mesh)
    seq = [reused.render(1, R, t, K, 256, 256, lit).rgb for lit in lights]
    for lit, got in zip(lights, seq):
        fresh = create_renderer("osmesa")
        fresh.add_object(1, model.mesh)
        assert np.array_equal(fresh.render(1, R, t, K, 256, 256, lit).rgb, got)
        fresh.close()
    reused.close()
