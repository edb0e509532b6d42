"""Object models: loading, units, exact diameter, FPS keypoints on the surface."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pvnet_data.errors import ModelError
from pvnet_data.keypoints import farthest_point_sampling, sample_surface
from pvnet_data.assets.models import exact_diameter, load_model

from conftest import DEMO_MESH


def test_diameter_is_exact_against_brute_force():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(600, 3)) * [0.05, 0.02, 0.01]
    brute = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1).max())
    assert exact_diameter(pts) == pytest.approx(brute, rel=1e-12)
    box = trimesh.creation.box(extents=[0.1, 0.2, 0.3])
    assert exact_diameter(box.vertices) == pytest.approx(np.sqrt(0.01 + 0.04 + 0.09), rel=1e-12)


def test_units_and_model_info(tmp_path):
    box = trimesh.creation.box(extents=[100.0, 40.0, 20.0])  # millimetres
    box.apply_translation([10.0, 0, 0])
    path = tmp_path / "box.ply"
    box.export(path)
    m = load_model(path, "mm", obj_id=5, name="box")
    np.testing.assert_allclose(m.info.bbox_size, [0.1, 0.04, 0.02], atol=1e-12)
    np.testing.assert_allclose(m.info.center_3d, [0.01, 0, 0], atol=1e-12)
    assert m.info.diameter == pytest.approx(np.sqrt(0.1 ** 2 + 0.04 ** 2 + 0.02 ** 2))
    assert m.info.corners_3d.shape == (8, 3) and m.info.keypoints_3d.shape == (9, 3)
    np.testing.assert_allclose(m.info.keypoints_3d[-1], m.info.center_3d)
    # The surface points farthest from a box's centre are its corners: FPS starts
    # at one, and the next corner at least half a diagonal away is as far from the set.
    corners = {tuple(np.round(c, 9)) for c in m.info.corners_3d}
    assert {tuple(np.round(k, 9)) for k in m.info.keypoints_3d[:2]} <= corners


def test_fps_keypoints_on_surface_spread_and_deterministic():
    m = load_model(DEMO_MESH, "m", keypoint_count=8)
    kps = m.info.keypoints_3d[:-1]
    pytest.importorskip("rtree", reason="trimesh.proximity needs rtree (the test extra)")
    _, dist, _ = trimesh.proximity.closest_point(m.mesh, kps)
    assert dist.max() < 1e-7  # on the surface
    # First pick: the surface point farthest from the centre (checked on dense samples).
    dense = np.concatenate([m.vertices, sample_surface(m.vertices, m.faces, 20000)])
    farthest = np.linalg.norm(dense - m.info.center_3d, axis=1).max()
    assert np.linalg.norm(kps[0] - m.info.center_3d) == pytest.approx(farthest)
    # Well spread: FPS beats the best of many random 8-point picks on minimum spacing.
    def min_spacing(p):
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        return d[np.triu_indices(len(p), 1)].min()
    rng = np.random.default_rng(0)
    best_random = max(min_spacing(dense[rng.choice(len(dense), 8, replace=False)]) for _ in range(200))
    assert min_spacing(kps) > best_random
    assert min_spacing(kps) > 0.25 * m.info.diameter
    again = load_model(DEMO_MESH, "m", keypoint_count=8)
    np.testing.assert_array_equal(again.info.keypoints_3d, m.info.keypoints_3d)
    assert again.digest == m.digest


def test_fps_greedy_rule_on_a_line():
    pts = np.array([[x, 0.0, 0.0] for x in [0, 1, 2, 3, 4, 10]])
    picked = farthest_point_sampling(pts, 3, start=np.array([2.0, 0, 0]))
    np.testing.assert_array_equal(picked[:, 0], [10, 0, 4])


def test_bad_meshes_are_named(tmp_path):
    broken = tmp_path / "broken.ply"
    broken.write_text("ply\nformat ascii 1.0\nelement vertex 3\nthis is not a ply\n")
    with pytest.raises(ModelError, match=r"broken.ply: "):
        load_model(broken, "m")
    cloud = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).normal(size=(10, 3))).export(cloud)
    with pytest.raises(ModelError, match=r"cloud.ply: the file has no triangle faces"):
        load_model(cloud, "m")
    with pytest.raises(ModelError, match="mesh file not found"):
        load_model(tmp_path / "none.obj", "m")


def test_textured_obj_keeps_its_texture():
    m = load_model(DEMO_MESH, "m")
    assert m.mesh.visual.kind == "texture"
    assert len(m.faces) == 12096


def test_glb_loads_with_its_texture(tmp_path):
    m = load_model(DEMO_MESH, "m")
    path = tmp_path / "demo.glb"
    m.mesh.export(path)
    g = load_model(path, "m")
    assert g.mesh.visual.kind == "texture" and len(g.faces) == len(m.faces)
    assert g.info.diameter == pytest.approx(m.info.diameter, rel=1e-6)
    np.testing.assert_allclose(g.info.keypoints_3d[-1], m.info.center_3d, atol=1e-6)


def test_model_info_cache_gives_the_same_model_bit_for_bit(tmp_path, monkeypatch):
    """The cached keypoints, hull and diameter are those computed afresh, to the
    bit; a damaged cache file is recomputed; other keypoint settings are
    another entry; ``off`` writes nothing."""
    monkeypatch.setenv("PVNET_DATA_CACHE", "off")
    fresh = load_model(DEMO_MESH, "m", keypoint_count=8)
    folder = tmp_path / "cache"
    monkeypatch.setenv("PVNET_DATA_CACHE", str(folder))

    def same(m):
        assert m.info.to_json() == fresh.info.to_json() and m.digest == fresh.digest
        assert np.array_equal(m.hull_vertices, fresh.hull_vertices) and m.hull_vertices.dtype == np.float64

    same(load_model(DEMO_MESH, "m", keypoint_count=8))  # computed, stored
    (entry,) = folder.glob("*.npz")
    same(load_model(DEMO_MESH, "m", keypoint_count=8))  # read back
    entry.write_bytes(entry.read_bytes()[:100])  # a crash mid-write, or a foreign file
    same(load_model(DEMO_MESH, "m", keypoint_count=8))
    assert len(entry.read_bytes()) > 100  # replaced
    other = load_model(DEMO_MESH, "m", keypoint_count=4)
    assert len(other.info.keypoints_3d) == 5 and len(list(folder.glob("*.npz"))) == 2
    scaled = load_model(DEMO_MESH, "mm", keypoint_count=8)  # the units change the mesh, so the key
    assert scaled.info.diameter == pytest.approx(fresh.info.diameter * 1e-3) and len(list(folder.glob("*.npz"))) == 3
