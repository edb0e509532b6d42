"""Object models (pvnet_data.assets.models): loading, units, exact diameter,
the model info (keypoints from tests/test_keypoints.py's FPS), bad meshes named."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pvnet_data.errors import ModelError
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
