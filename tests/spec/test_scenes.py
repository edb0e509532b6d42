"""The ``scenes:`` section and the material ranges (pvnet_data.spec.scenes):
each bad field is named; objects drop inside the room."""

from __future__ import annotations

import pytest

from pvnet_data.spec import MaterialSpec, ScenesSpec


@pytest.mark.parametrize("override, field, words", [
    ("scenes={views: 2}", "scenes.count", "missing required field"),
    ("scenes={count: 1, views: 0}", "scenes.views", "greater than or equal to 1"),
    ("scenes={count: 1, placement: stack}", "scenes.placement", "'drop' or 'upright'"),
    ("scenes={count: 1, spawn_size_m: 3}", "scenes", "spawn_size_m: expected at most room.size_m (2.0), got 3.0"),
    ("scenes={count: 1, lights: {spots: [0, 5]}}", "scenes.lights.spots", "<= 4"),
    ("scenes={count: 1, cameras: {elevation_deg: [5, 95]}}", "scenes.cameras.elevation_deg", "<= 90"),
    ("scenes={count: 1, materials: {roughness: [0.5, 1.5]}}", "scenes.materials.roughness", "<= 1"),
])
def test_bad_fields_are_named(named_both_ways, override, field, words):
    named_both_ways(override, field, words)


def test_objects_drop_into_half_the_room_unless_told():
    assert ScenesSpec(count=1).spawn_side_m == 1.0  # the default room is 2 m
    assert ScenesSpec(count=1, room={"size_m": 5.0}).spawn_side_m == 2.5
    assert ScenesSpec(count=1, spawn_size_m=0.4).spawn_side_m == 0.4
    assert ScenesSpec(count=1, room={"size_m": 5.0}, spawn_size_m=5.0).spawn_side_m == 5.0  # the whole floor


@pytest.mark.parametrize("fields, default", [
    ({}, True), ({"color_jitter": 0.1}, False), ({"roughness": (0, 1)}, False), ({"metallic": (0, 0)}, False),
])
def test_default_materials_change_nothing(fields, default):
    assert MaterialSpec(**fields).is_default is default
    assert ScenesSpec(count=1).materials.is_default is False  # scenes draw materials by default
