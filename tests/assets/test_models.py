"""Object models (pvnet_data.assets.models): loading, units, exact diameter,
the model info (keypoints from tests/test_keypoints.py's FPS), bad meshes named;
distractors of a BOP models folder with their colours and textures, and the digest of what they read."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import trimesh

from pvnet_data.errors import ModelError
from pvnet_data.assets.models import distractors_digest, exact_diameter, load_model, spec_distractors, vertex_colors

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


def _bop_spec(tmp_path, **distractors):
    import yaml

    from pvnet_data.spec import load_spec

    from conftest import tiny_spec_dict

    spec = tiny_spec_dict(tmp_path / "out", composites={"count": 1, "distractors": distractors})
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump(spec))
    return load_spec(tmp_path / "spec.yaml")


def test_bop_distractors_load_in_mm_with_their_colours_and_texture(tmp_path):
    from PIL import Image

    from tiny_bop import EXTENTS_MM, TEXTURE_COLOURS, VERTEX_COLOURS, write_bop_models

    folder = write_bop_models(tmp_path / "tless" / "models")
    spec = _bop_spec(tmp_path, bop_models="tless/models", ids=[2, 1])
    coloured_file = trimesh.load(folder / "obj_000001.ply", process=False)  # as BOP's files hold them
    textured, coloured = spec_distractors(spec, spec.composites.distractors, 500)
    assert [m.info.obj_id for m in (textured, coloured)] == [500, 501]  # renderer ids, in the order of ids
    assert [m.origin for m in (textured, coloured)] == [{"bop_models": "tless/models", "obj_id": 2},
                                                       {"bop_models": "tless/models", "obj_id": 1}]
    assert (textured.info.name, coloured.info.name) == ("obj_000002", "obj_000001")
    for m, obj_id in ((textured, 2), (coloured, 1)):
        np.testing.assert_allclose(m.mesh.extents, np.asarray(EXTENTS_MM[obj_id]) / 1000, atol=1e-9)  # mm to m
    assert coloured.mesh.visual.kind == "vertex"
    np.testing.assert_array_equal(coloured.mesh.visual.vertex_colors[:, :3], coloured_file.visual.vertex_colors[:, :3])
    assert {tuple(c) for c in coloured.mesh.visual.vertex_colors[:, :3]} == set(VERTEX_COLOURS)
    assert textured.mesh.visual.kind == "texture"
    image = np.asarray(textured.mesh.visual.material.image.convert("RGB"))
    np.testing.assert_array_equal(image, np.asarray(Image.open(folder / "obj_000002.png").convert("RGB")))
    assert {tuple(c) for c in vertex_colors(textured.mesh)[:, :3]} == set(TEXTURE_COLOURS)  # the UVs in each half
    every = spec_distractors(spec, spec.composites.distractors.model_copy(update={"ids": None}), 0)
    assert [m.origin["obj_id"] for m in every] == [1, 2]  # ids None (a spec made in Python): all, in id order


def test_the_distractor_digest_follows_the_files_a_section_reads(tmp_path):
    from tiny_bop import write_bop_models

    folder = write_bop_models(tmp_path / "models")
    spec = _bop_spec(tmp_path, bop_models="models")
    both = distractors_digest(spec, spec.composites.distractors)
    only_1 = distractors_digest(spec, spec.composites.distractors.model_copy(update={"ids": (1,)}))
    assert len({both, only_1}) == 2
    with open(folder / "obj_000002.png", "ab") as f:  # the texture of object 2 changes: so does the digest
        f.write(b"\0")
    assert distractors_digest(spec, spec.composites.distractors) != both
    assert distractors_digest(spec, spec.composites.distractors.model_copy(update={"ids": (1,)})) == only_1
    (tmp_path / "meshes").mkdir()
    trimesh.creation.box(extents=[10.0, 10.0, 10.0]).export(tmp_path / "meshes" / "box.ply")
    plain = _bop_spec(tmp_path, dir="meshes", units="mm")
    size = (tmp_path / "meshes" / "box.ply").stat().st_size
    assert distractors_digest(plain, plain.composites.distractors) == hashlib.sha256(f"box.ply:{size}\n".encode()) \
        .hexdigest()  # a folder's meshes: as they always were, each path and size
    assert distractors_digest(plain, plain.composites.distractors.model_copy(update={"dir": None})) is None
