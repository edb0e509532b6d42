"""FPS keypoints (pvnet_data.keypoints): surface points uniform by area, on the
triangles; greedy farthest point sampling against a from-scratch reference;
the demo object's keypoints on its surface, spread wider than random picks,
and the same every time."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pvnet_data.assets.models import load_model
from pvnet_data.keypoints import farthest_point_sampling, sample_surface, surface_keypoints

from conftest import DEMO_MESH

# Two triangles in the plane z = 0: the first of area 1/2, the second of area 3/2.
VERTICES = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [2.0, 0.0, 0.0], [5.0, 0.0, 0.0],
                     [2.0, 1.0, 0.0]])
FACES = np.array([[0, 1, 2], [3, 4, 5]])


def test_surface_points_lie_on_the_triangles_uniform_by_area():
    pts = sample_surface(VERTICES, FACES, 40000, seed=1)
    assert pts.shape == (40000, 3) and np.all(pts[:, 2] == 0.0)
    first = (pts[:, 0] >= 0) & (pts[:, 1] >= 0) & (pts[:, 0] + pts[:, 1] <= 1 + 1e-12)
    second = (pts[:, 0] >= 2) & (pts[:, 1] >= 0) & ((pts[:, 0] - 2) / 3 + pts[:, 1] <= 1 + 1e-12)
    assert np.all(first ^ second)  # each point on exactly one triangle
    assert second.mean() == pytest.approx(0.75, abs=0.01)  # 3/2 of the area 2
    # Uniform inside a triangle: the part of the first with x + y <= 1/sqrt(2) holds half its area.
    inner = first & (pts[:, 0] + pts[:, 1] <= 1 / np.sqrt(2))
    assert inner.sum() / first.sum() == pytest.approx(0.5, abs=0.02)
    np.testing.assert_array_equal(sample_surface(VERTICES, FACES, 100, seed=1), sample_surface(VERTICES, FACES, 100, 1))
    assert not np.array_equal(sample_surface(VERTICES, FACES, 100, seed=2), sample_surface(VERTICES, FACES, 100, 1))


def test_a_mesh_without_area_is_refused():
    with pytest.raises(ValueError, match="no surface area"):
        sample_surface(np.zeros((3, 3)), np.array([[0, 1, 2]]), 10)


def _fps_by_definition(points, count, start):
    """Each pick the point whose distance to the nearest of start and the picks
    so far is largest, recomputed from scratch every time (ties: lowest index)."""
    chosen = [np.asarray(start, float)]
    out = []
    for _ in range(count):
        d = np.array([min(np.linalg.norm(p - c) for c in chosen) for p in points])
        best = points[int(np.argmax(d))]
        out.append(best)
        chosen.append(best)
    return np.array(out)


def test_fps_is_the_greedy_rule_computed_from_scratch():
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(200, 3))
    start = np.array([0.1, -0.2, 0.3])
    np.testing.assert_array_equal(farthest_point_sampling(pts, 12, start), _fps_by_definition(pts, 12, start))
    with pytest.raises(ValueError, match="cannot pick 201 keypoints from 200 points"):
        farthest_point_sampling(pts, 201, start)


def test_surface_keypoints_end_with_the_centre():
    center = np.array([2.0, 0.3, 0.0])
    kps = surface_keypoints(VERTICES, FACES, center, count=4, surface_samples=500)
    assert kps.shape == (5, 3) and np.array_equal(kps[-1], center)
    np.testing.assert_array_equal(kps[0], [5.0, 0.0, 0.0])  # the vertex farthest from the centre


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

