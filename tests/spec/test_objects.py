"""The ``objects:`` and ``keypoints:`` sections (pvnet_data.spec.objects):
each bad field is named; symmetries are BOP's rigid 4x4 transforms and unit
axes."""

from __future__ import annotations

import math

import numpy as np
import pydantic
import pytest

from pvnet_data.geometry import rotation_about_axis
from pvnet_data.spec import ContinuousSymmetry, SymmetrySpec


@pytest.mark.parametrize("override, field, words", [
    ("objects.0.units=inch", "objects[0].units", "'m', 'cm' or 'mm'"),
    ("objects.0.id=0", "objects[0].id", "greater than or equal to 1"),
    ("objects.0.name=a b", "objects[0].name", "should match pattern"),
    ("objects.0.symmetries={discrete: [[1, 0, 0]]}", "objects[0].symmetries.discrete",
     "expected 16 numbers (a 4x4 row-major transform), got 3"),
    ("objects.0.symmetries={discrete: [[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}",
     "objects[0].symmetries.discrete", "expected a rigid transform"),
    ("objects.0.symmetries={discrete: [[-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}",
     "objects[0].symmetries.discrete", "expected a rotation (determinant +1), got a reflection"),
    ("objects.0.symmetries={continuous: [{axis: [0, 0, 0]}]}", "objects[0].symmetries.continuous[0].axis",
     "expected a non-zero axis"),
    ("keypoints.count=0", "keypoints.count", "greater than or equal to 1"),
])
def test_bad_fields_are_named(named_both_ways, override, field, words):
    named_both_ways(override, field, words)


def test_an_axis_is_kept_as_a_unit_vector():
    assert ContinuousSymmetry(axis=(0, 3, 4)).axis == pytest.approx((0.0, 0.6, 0.8))


def test_a_rigid_transform_is_a_symmetry_and_a_scaled_one_is_not():
    T = np.eye(4)
    T[:3, :3] = rotation_about_axis(np.array([0.0, 0.0, 1.0]), math.pi / 2)
    T[:3, 3] = [1.0, 2.0, 3.0]  # translations in the mesh's units, as BOP's
    assert SymmetrySpec(discrete=[T.ravel().tolist()]).discrete[0] == pytest.approx(T.ravel())
    scaled = T.copy()
    scaled[:3, :3] *= 1.01
    with pytest.raises(pydantic.ValidationError, match="an orthonormal rotation"):
        SymmetrySpec(discrete=[scaled.ravel().tolist()])
    with pytest.raises(pydantic.ValidationError, match="last row 0 0 0 1"):
        bad = np.eye(4)
        bad[3, 0] = 1.0
        SymmetrySpec(discrete=[bad.ravel().tolist()])
