"""Symmetric objects' canonical poses (pvnet_data.pvnet.symmetry), pure numpy
(no torch): the transforms BOP's symmetries stand for, each mapping a model
with that symmetry onto itself; equivalent poses share one canonical pose,
the equivalent pose nearest the identity, and the object looks the same in it."""

from __future__ import annotations

import numpy as np

from pvnet_data.geometry import project_points, rotation_about_axis
from pvnet_data.pvnet.symmetry import CONTINUOUS_STEPS, canonical_pose, symmetry_transforms

HALF_Z = np.diag([-1.0, -1.0, 1.0, 1.0])  # a half turn about z, as BOP writes it (16 numbers, row-major)


def _angle_deg(R) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def test_symmetric_poses_share_one_canonical_pose():
    transforms = symmetry_transforms(discrete=[np.diag([-1.0, -1.0, 1.0, 1.0]).ravel().tolist()])  # 180 deg about z
    rng = np.random.default_rng(3)
    kp3 = rng.normal(size=(9, 3)) * 0.05
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
    for _ in range(20):
        R = rotation_about_axis(rng.normal(size=3), rng.uniform(0, np.pi))
        t = np.array([0.0, 0.0, 0.8])
        R2 = R @ rotation_about_axis([0, 0, 1], np.pi)  # the same view of the symmetric object
        a, b = canonical_pose(R, t, transforms), canonical_pose(R2, t, transforms)
        np.testing.assert_allclose(a[0], b[0], atol=1e-9)
        np.testing.assert_allclose(project_points(kp3, K, *a), project_points(kp3, K, *b), atol=1e-6)
    c = symmetry_transforms(continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 0]}])
    R = rotation_about_axis([1, 0, 0], 0.4)
    ra = canonical_pose(R @ rotation_about_axis([0, 0, 1], 1.0), np.zeros(3), c)[0]
    rb = canonical_pose(R @ rotation_about_axis([0, 0, 1], -2.0), np.zeros(3), c)[0]
    assert np.degrees(np.arccos(np.clip((np.trace(ra.T @ rb) - 1) / 2, -1, 1))) < 1.5  # one step of 360


def test_the_transforms_are_the_identity_then_each_symmetry():
    assert len(symmetry_transforms()) == 1 and np.array_equal(symmetry_transforms()[0], np.eye(4))
    d = symmetry_transforms(discrete=[HALF_Z.ravel().tolist()])
    assert len(d) == 2 and np.array_equal(d[1], HALF_Z)
    c = symmetry_transforms(continuous=[{"axis": [0, 0, 1]}])
    assert len(c) == CONTINUOUS_STEPS
    both = symmetry_transforms(discrete=[np.diag([1.0, -1.0, -1.0, 1.0]).ravel()], continuous=[{"axis": [0, 0, 1]}])
    assert len(both) == 1 + 1 + (CONTINUOUS_STEPS - 1) * 2  # and each pair composed


def test_a_continuous_symmetry_turns_about_its_axis_through_its_offset():
    """Points on the axis stay; every other point keeps its distance to the axis."""
    axis, offset = np.array([0.0, 0.6, 0.8]), np.array([0.01, -0.02, 0.03])
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(50, 3)) * 0.05
    on_axis = offset + np.outer(np.linspace(-0.1, 0.1, 5), axis)

    def radius(p):
        rel = p - offset
        return np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)

    for T in symmetry_transforms(continuous=[{"axis": axis.tolist(), "offset": offset.tolist()}])[1::37]:
        moved = pts @ T[:3, :3].T + T[:3, 3]
        np.testing.assert_allclose(on_axis @ T[:3, :3].T + T[:3, 3], on_axis, atol=1e-12)
        np.testing.assert_allclose(radius(moved), radius(pts), atol=1e-12)
        np.testing.assert_allclose(moved @ axis, pts @ axis, atol=1e-12)  # no shift along it


def test_the_canonical_pose_is_the_equivalent_one_least_turned():
    transforms = symmetry_transforms(discrete=[HALF_Z.ravel()])
    rng = np.random.default_rng(6)
    for _ in range(20):
        R = rotation_about_axis(rng.normal(size=3), rng.uniform(0, np.pi))
        t = rng.normal(size=3)
        Rc, tc = canonical_pose(R, t, transforms)
        candidates = [(R @ S[:3, :3], R @ S[:3, 3] + t) for S in transforms]
        assert _angle_deg(Rc) == min(_angle_deg(Ra) for Ra, _ in candidates)
        assert any(np.allclose(Rc, Ra) and np.allclose(tc, ta) for Ra, ta in candidates)


def test_an_object_without_symmetries_keeps_its_pose():
    R, t = rotation_about_axis([1, 1, 0], 2.5), np.array([0.1, 0.0, 0.9])
    Rc, tc = canonical_pose(R, t, symmetry_transforms())
    np.testing.assert_array_equal(Rc, R)
    np.testing.assert_array_equal(tc, t)
