"""A ``scenes:`` section that cannot be made stops ``render`` before anything
is written, naming the spec file and the field (pvnet_data.generation.
scenes_checks); the scenes' hash input names the simulation's version, and
a spec without scenes keeps its hash. No renderer and no pybullet here."""

from __future__ import annotations

import pytest
import trimesh
import yaml

from pvnet_data import render_dataset
from pvnet_data.errors import SpecError
from pvnet_data.generation import scenes as scenes_part
from pvnet_data.generation.render_job import spec_job
from pvnet_data.generation.scenes_checks import check_scenes
from pvnet_data.spec import load_spec

from conftest import REPO, tiny_spec_dict


def scene_spec(tmp, objects=None, **scenes):
    spec = tiny_spec_dict(tmp / "out", **{"renders.count": 0, "output.shard_size": 3})
    if objects is not None:
        spec["objects"] = objects
    spec["scenes"] = {"count": 400, "views": 1, **scenes}
    path = tmp / "scenes.yaml"
    path.write_text(yaml.safe_dump(spec))
    return load_spec(path), path


def box_object(tmp, size, name="box"):
    mesh = trimesh.creation.box((size, size, size))
    path = tmp / f"{name}.ply"
    mesh.export(path)
    return {"id": 1, "name": name, "mesh": str(path), "units": "m"}


def refuses_before_writing(spec, path, field, words):
    """check_scenes and render both raise SpecError(path, field); render writes nothing."""
    with pytest.raises(SpecError, match=words) as caught:
        check_scenes(spec)
    assert caught.value.file == path.resolve() and caught.value.field == field, caught.value
    with pytest.raises(SpecError, match=words):
        render_dataset(spec, renderer_factory=None, workers=1, progress=False)  # refused before any renderer
    assert not (path.parent / "out").exists(), "a refused spec wrote files"


def test_upright_footprints_larger_than_the_spawn_square_stop_before_writing(tmp_path):
    pytest.importorskip("networkx", reason="upright placement needs networkx (the scenes extra)")
    # 11 boxes of 7 cm: 0.0539 m^2 of footprints in a 0.2 m square (0.04 m^2); a scene drawing 1 is fine.
    spec, path = scene_spec(tmp_path, [box_object(tmp_path, 0.07)], instances=[1, 11], placement="upright",
                            spawn_size_m=0.2)
    refuses_before_writing(spec, path, "scenes.spawn_size_m",
                           r"largest count scenes\.instances allows \(11 of each of the 1 objects.*the objects' "
                           r"upright footprints alone cover 0\.0539 m\^2, more than the spawn square of 0\.2 m")
    check_scenes(scene_spec(tmp_path, [box_object(tmp_path, 0.07)], instances=[1, 8], placement="upright",
                            spawn_size_m=0.2)[0])  # 0.0392 m^2: fits


def test_a_drop_that_covers_the_floor_many_times_stops_before_writing(tmp_path):
    # 32 boxes of 20 cm: a mean footprint of 0.06 m^2 each, 7.7 floors of a 0.5 m room (at most 3).
    spec, path = scene_spec(tmp_path, [box_object(tmp_path, 0.2)], instances=[1, 32],
                            room={"size_m": 0.5, "height_m": 2.0}, cameras={"distance_m": [0.05, 0.1],
                                                                            "min_distance_m": 0.0})
    refuses_before_writing(spec, path, "scenes.instances", r"\(32 of each of the 1 objects, 32 in all; the worst case"
                                                           r".*the objects alone cover 7\.7 floors of the 0\.5 m room")


def test_an_object_wider_than_the_room_stops_before_writing(tmp_path):
    spec, path = scene_spec(tmp_path, [box_object(tmp_path, 0.3)], room={"size_m": 0.4, "height_m": 1.0},
                            cameras={"distance_m": [0.05, 0.1], "min_distance_m": 0.0})
    refuses_before_writing(spec, path, "scenes.room.size_m", r"box \(520 mm across\) does not fit in a room of 0\.4 m")


def test_cameras_that_cannot_be_inside_the_room_stop_before_writing(tmp_path):
    # A 0.5 m room: no camera 1 m from anything fits, whatever its elevation.
    spec, path = scene_spec(tmp_path, room={"size_m": 0.5, "height_m": 0.5}, cameras={"distance_m": [1.0, 1.5]})
    refuses_before_writing(spec, path, "scenes.cameras.distance_m",
                           r"no camera 1 m or more from a point of interest.*every view would be skipped")
    # Nearer ones, or steep ones in a tall room, do.
    check_scenes(scene_spec(tmp_path, room={"size_m": 0.5, "height_m": 0.5}, cameras={"distance_m": [0.3, 1.5]})[0])
    check_scenes(scene_spec(tmp_path, room={"size_m": 0.5, "height_m": 2.0}, cameras={"distance_m": [1.0, 1.5]})[0])


def test_cameras_that_are_always_too_near_stop_before_writing(tmp_path):
    # Cameras at most 0.1 m from a target's centre, none nearer than 0.3 m to any object: never.
    spec, path = scene_spec(tmp_path, cameras={"distance_m": [0.05, 0.1]})
    refuses_before_writing(spec, path, "scenes.cameras.min_distance_m",
                           r"every camera would be nearer than 0\.3 m to its target.*every view would be skipped")
    check_scenes(scene_spec(tmp_path, cameras={"distance_m": [0.05, 0.1], "min_distance_m": 0.0})[0])


def test_the_recipe_passes_the_checks():
    check_scenes(load_spec(REPO / "recipes" / "scenes.yaml"))


def test_the_simulation_version_is_in_the_hash_of_scenes_only(tmp_path, monkeypatch):
    """Scenes made by another simulation are other scenes: a resume never mixes
    them (another hash); a spec without scenes keeps its hash."""
    spec, _ = scene_spec(tmp_path)
    demo = load_spec(REPO / "recipes" / "demo.yaml")
    assert "scene_physics" in spec_job(spec).provenance["assets"]
    assert scenes_part.scenes_assets(demo) == {}
    before, demo_before = spec_job(spec).digest, spec_job(demo).digest
    monkeypatch.setattr(scenes_part, "PHYSICS_VERSION", scenes_part.PHYSICS_VERSION + 1)
    assert spec_job(spec).digest != before
    assert spec_job(demo).digest == demo_before
