"""The ``camera:``, ``backgrounds:`` and ``renders:`` sections
(pvnet_data.spec.renders): each bad field is named, with what was expected."""

from __future__ import annotations

import pydantic
import pytest

from pvnet_data.spec import CameraSpec, ViewpointSpec


@pytest.mark.parametrize("override, field, words", [
    ("camera.width=abc", "camera.width", "integer"),
    ("camera.width=3", "camera.width", "greater than or equal to 8"),
    ("camera.K=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]", "camera.K", "[0, 0, 1]"),
    ("camera.K=[[500, 1, 80], [0, 500, 60], [0, 0, 1]]", "camera.K", "expected no skew (K[0][1] = 0), got 1.0"),
    ("camera.K=[[-5, 0, 80], [0, 500, 60], [0, 0, 1]]", "camera.K", "expected positive focal lengths"),
    ("renders.viewpoints.distance_m=[2, 1]", "renders.viewpoints.distance_m", "lo <= hi"),
    ("renders.viewpoints.elevation_deg=[-100, 90]", "renders.viewpoints.elevation_deg", ">= -90"),
    ("renders.viewpoints.distance_m=[1]", "renders.viewpoints.distance_m", "expected two numbers [lo, hi]"),
    ("renders.viewpoints.azimuth_deg=[-90, 300]", "renders.viewpoints", "a span of at most 360 degrees"),
    ("renders.count=-1", "renders.count", "greater than or equal to 0, got -1"),
    ("renders.shading=flat", "renders.shading", "'pbr' or 'phong'"),
    ("renders.lighting.count=[1, 9]", "renders.lighting.count", "<= 8"),
])
def test_bad_fields_are_named(named_both_ways, override, field, words):
    named_both_ways(override, field, words)


def test_a_camera_keeps_its_matrix_and_an_azimuth_span_of_360_is_allowed():
    K = ((500.0, 0.0, 80.5), (0.0, 510.0, 60.25), (0.0, 0.0, 1.0))
    assert CameraSpec(width=160, height=120, K=K).K == K
    assert ViewpointSpec(azimuth_deg=(-90, 270)).azimuth_deg == (-90.0, 270.0)
    with pytest.raises(pydantic.ValidationError):
        ViewpointSpec(azimuth_deg=(-90, 270.5))
