"""The built-in assets (pvnet_data.assets.synthetic): the demo object is a
closed surface (merged at its seam and poles: watertight, a sphere's Euler
number, outward faces) that no half or quarter turn maps onto itself, so its
pose is unambiguous; its texture differs side to side; the files written load
back as that mesh; procedural backgrounds are random, reproducible and not flat."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pvnet_data import metrics
from pvnet_data.assets.synthetic import demo_mesh, demo_texture, procedural_background, write_demo_object
from pvnet_data.geometry import rotation_about_axis


@pytest.mark.parametrize("rows, cols", [(64, 96), (5, 7)])
def test_the_demo_mesh_is_a_closed_outward_surface(rows, cols):
    vertices, faces, uv = demo_mesh(rows, cols)
    assert vertices.shape == ((rows + 1) * (cols + 1), 3) and len(faces) == 2 * rows * cols - 2 * cols
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.merge_vertices()  # the duplicated seam column and pole rows
    assert mesh.is_watertight and mesh.euler_number == 2  # a sphere's topology
    assert mesh.volume > 0  # faces wound outwards


def test_no_half_or_quarter_turn_maps_the_demo_object_onto_itself():
    vertices, _, _ = demo_mesh()
    center = vertices.mean(0)
    pts = vertices - center
    def apart(R):  # ADD-S of the object turned by R against itself
        return metrics.adds(R, np.zeros(3), np.eye(3), np.zeros(3), pts)

    step = apart(rotation_about_axis([0, 0, 1], 2 * np.pi / 96))  # one column of the grid: only the sampling differs
    assert step < 0.0005
    for axis in np.eye(3):
        for angle in (np.pi / 2, np.pi):
            assert apart(rotation_about_axis(axis, angle)) > 0.001 > 2 * step  # over 1 mm apart


def test_the_texture_differs_side_to_side():
    tex = demo_texture(64)
    assert tex.shape == (64, 64, 3) and tex.dtype == np.uint8
    quarters = [tex[:, i * 16:(i + 1) * 16].reshape(-1, 3).mean(0) for i in range(4)]  # around the object
    assert min(np.abs(a - b).max() for i, a in enumerate(quarters) for b in quarters[i + 1:]) > 10


def test_the_written_object_loads_as_the_mesh(tmp_path):
    path = write_demo_object(tmp_path / "assets")
    assert sorted(p.name for p in path.parent.iterdir()) == ["demo_object.mtl", "demo_object.obj", "demo_object.png"]
    vertices, faces, uv = demo_mesh()
    lines = path.read_text().splitlines()  # read by hand, as OBJ is described
    v = np.array([[float(x) for x in line.split()[1:]] for line in lines if line.startswith("v ")])
    vt = np.array([[float(x) for x in line.split()[1:]] for line in lines if line.startswith("vt ")])
    f = np.array([[int(c.split("/")[0]) - 1 for c in line.split()[1:]] for line in lines if line.startswith("f ")])
    np.testing.assert_allclose(v, vertices, atol=5e-7)  # six decimals in the file
    np.testing.assert_allclose(vt, uv, atol=5e-7)
    np.testing.assert_array_equal(f, faces)
    loaded = trimesh.load(path, force="mesh")
    assert loaded.visual.kind == "texture" and loaded.visual.material.image.size == (256, 256)


@pytest.mark.parametrize("width, height", [(160, 120), (161, 121), (3, 2)])
def test_backgrounds_are_random_reproducible_and_not_flat(width, height):
    a = procedural_background(np.random.default_rng(1), width, height)
    assert a.shape == (height, width, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, procedural_background(np.random.default_rng(1), width, height))
    if width >= 100:
        b = procedural_background(np.random.default_rng(2), width, height)
        assert not np.array_equal(a, b)
        assert a.reshape(-1, 3).std(0).min() > 10  # clutter in every channel
