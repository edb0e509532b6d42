"""The placed scene as data (pvnet_data/generation/scene.py): the room's
planes face inwards and repeat their texture every tile, the lights point
where they say and give the irradiance drawn, and what a backend reads of
them (glow, material, power, depth range) is what they mean; checked with
geometry done here. No renderer."""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data.generation.scene import (ROOM_ROUGHNESS, Scene, SceneLight, lamp_power_w, primitive_mesh,
                                         room_surfaces, scene_lights)
from pvnet_data.spec.scenes import SceneLightsSpec


def _normal(mesh) -> np.ndarray:
    a, b, c = np.asarray(mesh.vertices)[mesh.faces[0]]
    n = np.cross(b - a, c - a)
    return n / np.linalg.norm(n)


def test_the_room_faces_inwards_and_repeats_its_texture_every_tile():
    texture = np.full((8, 8, 3), 77, np.uint8)
    surfaces = room_surfaces(4.0, 2.5, 0.5, texture, np.array([1.0, 0.5, 0.0]))
    assert len(surfaces) == 6 and [s.emissive for s in surfaces] == [False] * 5 + [True]
    inside = np.array([0.0, 0.0, 1.25])
    for s in surfaces:
        v = np.asarray(s.mesh.vertices)
        assert np.all(np.abs(v[:, :2]) <= 2.0 + 1e-12) and np.all((v[:, 2] >= 0) & (v[:, 2] <= 2.5))
        assert np.dot(_normal(s.mesh), inside - v[0]) > 0  # counter-clockwise seen from the room
        if not s.emissive:
            uv = np.asarray(s.mesh.visual.uv)
            for i, j in ((0, 1), (1, 2)):  # along each edge: one texture repeat per tile
                assert np.linalg.norm(uv[j] - uv[i]) == pytest.approx(np.linalg.norm(v[j] - v[i]) / 0.5)
            f = s.factors
            assert (f.base_color.tolist(), f.roughness, f.metallic) == ([1.0] * 4, ROOM_ROUGHNESS, 0.0)
    assert np.all(np.asarray(surfaces[0].mesh.vertices)[:, 2] == 0.0)  # the floor at z = 0
    np.testing.assert_allclose(surfaces[-1].glow, [1.0, 0.5, 0.0], atol=0.5 / 255)


def test_the_depth_range_holds_the_room_from_anywhere_in_it():
    surfaces = room_surfaces(4.0, 2.5, 0.5, np.zeros((2, 2, 3), np.uint8), np.ones(3))
    corners = np.concatenate([np.asarray(s.mesh.vertices) for s in surfaces])
    farthest = max(np.linalg.norm(a - b) for a in corners for b in corners)
    near, far = Scene((0,), (), surfaces, (), extent_m=float(np.linalg.norm([4.0, 4.0, 2.5]))).clip_range
    assert 0 < near <= 0.01 and far > farthest


def test_a_light_points_along_its_direction_and_brings_its_power():
    d = np.array([0.3, -0.4, -0.866])
    d /= np.linalg.norm(d)
    spot = SceneLight("spot", np.array([1.0, 2.0, 2.0]), d, np.ones(3), 3.0, 0.5)
    T = spot.T_world_from_light
    np.testing.assert_allclose(T[:3, :3] @ [0.0, 0.0, -1.0], d, atol=1e-12)  # OpenGL: the light looks down -z
    np.testing.assert_allclose(T[:3, 3], spot.position)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert spot.power_w == lamp_power_w(3.0) == pytest.approx(12.0 * np.pi)
    sun = SceneLight("directional", np.zeros(3), np.array([0.0, 0.0, -1.0]), np.ones(3), 2.0)
    assert sun.power_w == 2.0  # lux: Blender's sun strength
    assert spot.params()["cone_deg"] == pytest.approx(np.degrees(0.5))


def test_spot_lights_aim_at_the_point_of_interest_with_the_irradiance_drawn():
    spec = SceneLightsSpec(spots=(3, 3), spot_intensity=(2.0, 4.0), spot_distance_m=(1.0, 2.0))
    poi = np.array([0.2, -0.1, 0.4])
    lights, ambient = scene_lights(np.random.default_rng(5), spec, poi)
    assert [l.kind for l in lights] == ["directional", "spot", "spot", "spot"]
    np.testing.assert_array_equal(lights[0].direction, [0.0, 0.0, -1.0])
    for light in lights[1:]:
        to_poi = poi - light.position
        d = np.linalg.norm(to_poi)
        np.testing.assert_allclose(light.direction, to_poi / d, atol=1e-12)
        assert 1.0 <= d <= 2.0 and 2.0 <= light.intensity / d ** 2 <= 4.0  # irradiance at the poi: I / d^2
    assert ambient.shape == (3,) and len(set(ambient.tolist())) == 1


def test_a_primitive_is_of_its_size_and_one_colour():
    rng = np.random.default_rng(0)
    for _ in range(8):
        mesh, kind, draw = primitive_mesh(rng, (0.05, 0.1))
        assert kind in ("box", "cylinder", "sphere", "cone")
        assert np.all(mesh.extents <= 0.1 + 1e-9) and mesh.extents.max() >= 0.05 - 1e-9
        colours = np.asarray(mesh.visual.vertex_colors)
        assert (colours == colours[0]).all() and colours[0, 3] == 255 and colours[0, :3].min() >= 30
        # The draw the params record describes the mesh, measured from it.
        assert draw["primitive"] == kind and draw["color"] == colours[0, :3].tolist()
        if kind == "box":
            np.testing.assert_allclose(sorted(draw["extents_m"]), sorted(mesh.extents), atol=1e-12)
        else:
            radius = np.abs(mesh.vertices[:, :2]).max()  # about z: the round shapes' axis
            np.testing.assert_allclose(radius, draw["radius_m"], rtol=1e-6)
            height = draw.get("height_m", 2 * draw["radius_m"])
            np.testing.assert_allclose(mesh.extents[2], height, rtol=1e-6)
