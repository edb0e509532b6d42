"""Talking to pybullet (pvnet_data.generation.bullet): a convex hull goes in as
trimesh's OBJ file, and pybullet simulates it bit for bit as it did the hull
written by hand (every digit, qhull's faces of the vertices again)."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from pvnet_data.generation import bullet, physics
from pvnet_data.generation.physics import Room, collision_shape, settle


def _hand_written_hull_shape(p, cid, vertices, faces):
    """The writer trimesh's replaced: every digit (repr), and the faces of a
    second qhull of the vertices (not the faces handed in)."""
    v = np.ascontiguousarray(vertices, np.float64)
    path = os.path.join(bullet._HULLS[0], f"hand-{abs(hash(v.tobytes()))}.obj")
    with open(path, "w") as f:
        f.writelines(f"v {x!r} {y!r} {z!r}\n" for x, y, z in v.tolist())
        f.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in ConvexHull(v).simplices)
    try:
        return p.createCollisionShape(p.GEOM_MESH, fileName=path, physicsClientId=cid)
    finally:
        os.unlink(path)


def _meshes() -> list[trimesh.Trimesh]:
    rng = np.random.default_rng(3)
    blobs = [trimesh.Trimesh(rng.normal(size=(80, 3)) * [0.05, 0.03, 0.02], process=False) for _ in range(4)]
    return [trimesh.creation.box((0.1, 0.06, 0.04)), trimesh.creation.icosphere(2, 0.04),
            trimesh.creation.cone(0.03, 0.08, sections=24), trimesh.creation.cylinder(0.02, 0.1, sections=24), *blobs]


def test_the_hull_file_holds_the_hull_it_is_given(tmp_path):
    s = collision_shape(trimesh.creation.icosphere(1, 0.05), "ball")

    class Recorder:  # stands in for pybullet: keeps the file it is handed
        GEOM_MESH = 5

        def createCollisionShape(self, kind, fileName, physicsClientId):
            self.text = open(fileName).read()
            return 7

    p = Recorder()
    assert bullet.hull_shape(p, 0, s.vertices_body, s.hull.faces) == 7
    lines = p.text.splitlines()
    v = np.array([[float(x) for x in line.split()[1:]] for line in lines if line.startswith("v ")])
    f = np.array([[int(i) - 1 for i in line.split()[1:]] for line in lines if line.startswith("f ")])
    np.testing.assert_allclose(v, s.vertices_body, rtol=0, atol=1e-16)
    assert np.array_equal(f, s.hull.faces)
    assert not os.listdir(bullet._HULLS[0])  # removed once read


@pytest.mark.physics
def test_trimeshs_hull_file_simulates_as_the_hand_written_one(monkeypatch):
    shapes = [collision_shape(m, f"m{i}") for i, m in enumerate(_meshes())]
    room = Room(1.0, 0.4)
    for seed in range(3):
        ours = settle(shapes, room, seed)
        with monkeypatch.context() as m:
            m.setattr(physics, "hull_shape", _hand_written_hull_shape)
            hand = settle(shapes, room, seed)
        assert (ours.steps, ours.at_rest) == (hand.steps, hand.at_rest), seed
        assert np.array_equal(ours.T_world_from_obj, hand.T_world_from_obj), seed
