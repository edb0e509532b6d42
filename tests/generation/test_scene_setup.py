"""A scene's set-up as steps (pvnet_data.generation.scene_setup), each checked
without a renderer: the objects chosen, where they stand (upright: no
pybullet), the errors that name the spec's field, the camera drawn and the
scene's params, each against what it must be worked out another way."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import trimesh
import yaml

from pvnet_data.assets.backgrounds import Backgrounds
from pvnet_data.assets.models import spec_models
from pvnet_data.errors import SpecError
from pvnet_data.generation import scene_setup
from pvnet_data.generation.physics import SettledScene, collision_shape
from pvnet_data.generation.scene import primitive_mesh
from pvnet_data.generation.scene_setup import (CEILING, PLACEMENT_ATTEMPTS, TEXTURE_PX, WALL_MARGIN_M, ChosenObject,
                                               Placement, choose_objects, draw_camera, dress_scene, place_objects,
                                               placement_rng, scene_params, spec_room, target_centres)
from pvnet_data.spec import load_spec

from conftest import tiny_spec_dict

SCENES = {"count": 2, "views": 3, "instances": [2, 3], "distractors": {"primitives": [1, 2]},
          "room": {"size_m": 1.0, "height_m": 1.0}, "spawn_size_m": 0.4, "placement": "upright",
          "cameras": {"distance_m": [0.35, 0.5], "elevation_deg": [35, 80], "min_distance_m": 0.15}}


def _spec(tmp_path, **scenes):
    spec = tiny_spec_dict(tmp_path / "out", **{"renders.count": 0})
    spec["scenes"] = {**SCENES, **scenes}
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump(spec))
    return load_spec(tmp_path / "spec.yaml")


def _box(name="box") -> ChosenObject:
    return ChosenObject(trimesh.creation.box((0.1, 0.06, 0.04)), name, kept=False)


def test_the_objects_chosen_are_the_specs_then_the_primitives(tmp_path):
    spec = _spec(tmp_path)
    models = spec_models(spec)
    for seed in range(5):
        chosen = choose_objects(np.random.default_rng(seed), spec.scenes, models, [])
        targets = [c for c in chosen if c.model is not None]
        assert 2 <= len(targets) <= 3 and 1 <= len(chosen) - len(targets) <= 2
        assert chosen[:len(targets)] == tuple(targets)  # the targets first, then the primitives
        assert all(c.kept and c.obj_id == models[0].info.obj_id and c.mesh is models[0].mesh for c in targets)
        assert all(not c.kept and c.obj_id is None and c.name in ("box", "cylinder", "sphere", "cone")
                   for c in chosen[len(targets):])
        again = choose_objects(np.random.default_rng(seed), spec.scenes, models, [])
        assert [c.name for c in again] == [c.name for c in chosen]


def test_upright_objects_stand_on_the_floor_inside_the_spawn_square(tmp_path):
    spec = _spec(tmp_path)
    chosen = tuple(_box(f"box{i}") for i in range(4))
    shapes = [collision_shape(c.mesh, c.name) for c in chosen]
    placement = place_objects(chosen, shapes, np.random.default_rng(0), spec.scenes, spec.source, spec.seed, 0)
    assert placement.attempts == 1 and placement.at_rest and placement.T_world_from_obj.shape == (4, 4, 4)
    for c, T, hull in zip(chosen, placement.T_world_from_obj, placement.hulls_world):
        corners = np.asarray(c.mesh.vertices) @ T[:3, :3].T + T[:3, 3]  # the box's own corners, placed
        assert np.allclose(np.sort(hull, axis=0), np.sort(corners, axis=0))
        assert hull[:, 2].min() == pytest.approx(0.0, abs=1e-12)
        assert np.all(np.abs(hull[:, :2]) <= spec.scenes.spawn_side_m / 2 + 1e-12)


def test_objects_that_cannot_fit_name_the_specs_own_field(tmp_path):
    """The physics' room names the spec's settings itself: the error is the
    spec file's, its field ``scenes.room.size_m``, with the scene's count."""
    spec = _spec(tmp_path, placement="drop", room={"size_m": 0.3, "height_m": 1.0}, spawn_size_m=0.3)
    chosen = tuple(ChosenObject(trimesh.creation.box((0.1, 0.1, 0.1)), f"b{i}", kept=False) for i in range(40))
    shapes = [collision_shape(c.mesh, c.name) for c in chosen]
    with pytest.raises(SpecError, match=r"scenes\.room\.size_m: 40 objects cover .* \(scene 5: 40 objects;") as e:
        place_objects(chosen, shapes, np.random.default_rng(0), spec.scenes, spec.source, spec.seed, 5)
    assert (e.value.file, e.value.field) == (spec.source, "scenes.room.size_m")
    room = spec_room(spec.scenes)
    assert (room.size_m, room.spawn_size_m, room.size_field, room.spawn_field) == (
        0.3, 0.3, "scenes.room.size_m", "scenes.spawn_size_m")


def test_a_placement_that_cannot_be_used_is_drawn_again_from_its_own_generator(tmp_path, monkeypatch):
    spec = _spec(tmp_path, placement="drop")
    chosen = (_box(),)
    shapes = [collision_shape(chosen[0].mesh, "box")]
    seen = []

    def settle(shapes, room, rng, mode, min_gap_m):  # still moving, then through the ceiling, then at rest
        seen.append(rng.random())
        T = np.eye(4)[None].copy()
        T[0, 2, 3] = 5.0 if len(seen) == 2 else 0.02
        return SettledScene(T, 10 * len(seen), len(seen) > 1)

    monkeypatch.setattr(scene_setup, "settle", settle)
    placement = place_objects(chosen, shapes, np.random.default_rng(1), spec.scenes, spec.source, spec.seed, 4)
    assert placement.attempts == 3 and placement.steps == 30
    expected = [np.random.default_rng(1).random()] + [placement_rng(spec.seed, 4, a).random() for a in (1, 2)]
    assert seen == expected
    monkeypatch.setattr(scene_setup, "settle", lambda *a, **k: SettledScene(5.0 + np.eye(4)[None], 7, True))
    with pytest.raises(SpecError, match=rf"scenes\.room\.height_m: scene 4: none of {PLACEMENT_ATTEMPTS} placements "
                                        rf"of its 1 objects could be used \({CEILING}: {PLACEMENT_ATTEMPTS}\)"):
        place_objects(chosen, shapes, np.random.default_rng(1), spec.scenes, spec.source, spec.seed, 4)


@pytest.fixture(scope="module")
def placed(tmp_path_factory):
    """Three instances of the spec's object standing in the room: ``(spec, chosen, placement)``."""
    spec = _spec(tmp_path_factory.mktemp("placed"))
    model = spec_models(spec)[0]
    chosen = tuple(ChosenObject(model.mesh, model.info.name, model) for _ in range(3))
    shapes = [collision_shape(model.mesh, model.info.name)] * 3
    return spec, chosen, place_objects(chosen, shapes, np.random.default_rng(2), spec.scenes, spec.source, spec.seed, 0)


def test_a_camera_looks_at_a_targets_centre_from_its_shell(placed):
    spec, chosen, placement = placed
    sc = spec.scenes
    targets, centres = target_centres(chosen, placement.T_world_from_obj)
    assert targets == (0, 1, 2)
    for k, T in enumerate(placement.T_world_from_obj):
        np.testing.assert_allclose(centres[k], T[:3, :3] @ chosen[k].model.info.center_3d + T[:3, 3])
    rng, drawn, refused = np.random.default_rng(3), 0, set()
    for _ in range(200):
        camera, why = draw_camera(rng, sc, targets, centres, placement.hulls_world)
        if camera is None:
            refused.add(why)
            continue
        drawn += 1
        assert np.allclose(camera.poi, centres[targets.index(camera.target)])
        el, az = np.radians(camera.elevation_deg), np.radians(camera.azimuth_deg)
        where = camera.poi + camera.distance_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                                           np.sin(el)])
        R, t = camera.R_cam_from_world, camera.t_cam_from_world
        np.testing.assert_allclose(-R.T @ t, where, atol=1e-12)  # the camera where it was drawn
        np.testing.assert_allclose(R @ camera.poi + t, [0.0, 0.0, camera.distance_m], atol=1e-12)  # poi ahead
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert sc.cameras.distance_m[0] <= camera.distance_m <= sc.cameras.distance_m[1]
        assert np.all(np.abs(where[:2]) <= sc.room.size_m / 2 - WALL_MARGIN_M)
        assert min(np.linalg.norm(h - where, axis=1).min() for h in placement.hulls_world) >= sc.cameras.min_distance_m
        assert camera.params()["target"] == camera.target
    assert drawn > 50


def test_a_camera_outside_the_room_or_too_near_is_refused(placed, tmp_path):
    _, chosen, placement = placed  # standing within 0.2 m of the room's centre
    targets, centres = target_centres(chosen, placement.T_world_from_obj)
    far = _spec(tmp_path, room={"size_m": 0.5, "height_m": 1.0}, spawn_size_m=0.4,
                cameras={"distance_m": [2.0, 2.0], "elevation_deg": [10, 20], "min_distance_m": 0.0})
    assert draw_camera(np.random.default_rng(0), far.scenes, targets, centres, placement.hulls_world) == (
        None, "outside the room")
    near = _spec(tmp_path, cameras={"distance_m": [0.3, 0.3], "elevation_deg": [60, 60], "min_distance_m": 0.6})
    assert draw_camera(np.random.default_rng(0), near.scenes, targets, centres, placement.hulls_world) == (
        None, "too near an object")


def test_the_scene_params_say_what_was_drawn(placed):
    spec, chosen, placement = placed
    _, centres = target_centres(chosen, placement.T_world_from_obj)
    scene, room = dress_scene(np.random.default_rng(4), spec.scenes, (7, 0), chosen, placement, centres,
                              Backgrounds(None))
    params = scene_params(0, scene, room, placement)
    assert (params["scene"], params["texture"], params["placement_attempts"]) == (0, "procedural", 1)
    assert params["room_texture"] == {"name": "procedural", "kind": "procedural"}
    assert len(scene.surfaces) == 6 and params["ambient"] == float(scene.ambient[0])
    for o, c, T, p in zip(scene.objects, chosen, placement.T_world_from_obj, params["objects"]):
        assert o.mesh is c.mesh and np.array_equal(o.T_world_from_obj, T) and o.obj_id == c.obj_id
        assert p == {"name": c.name, "obj_id": c.obj_id, "T_world_from_obj": T.tolist(),
                     "color_scale": list(o.material.color_scale), "roughness": o.material.roughness,
                     "metallic": o.material.metallic}
    assert isinstance(placement, Placement) and len(params["lights"]) == len(scene.lights)


def test_the_params_hold_every_draw_of_the_scenes_generator(placed, tmp_path):
    """The materials, the texture's crop, the lights and the ambient in the
    params are the scene generator's draws, replayed here in dress_scene's order."""
    spec, chosen, placement = placed
    _, centres = target_centres(chosen, placement.T_world_from_obj)
    (tmp_path / "photos").mkdir()
    for k, size in enumerate(((700, 600), (900, 520))):
        cv2.imwrite(str(tmp_path / "photos" / f"p{k}.png"), np.full((size[1], size[0], 3), 60 * k, np.uint8))
    sc = spec.scenes.model_copy(update={"lights": spec.scenes.lights.model_copy(update={"spots": (2, 2)})})
    scene, room = dress_scene(np.random.default_rng(9), sc, (7, 0), chosen, placement, centres,
                              Backgrounds(tmp_path / "photos"))
    params = scene_params(0, scene, room, placement)
    rng, m, li = np.random.default_rng(9), sc.materials, sc.lights
    for o in params["objects"]:
        assert o["color_scale"] == rng.uniform(1 - m.color_jitter, 1 + m.color_jitter, size=3).tolist()
        assert (o["roughness"], o["metallic"]) == (rng.uniform(*m.roughness), rng.uniform(*m.metallic))
    k = int(rng.integers(2))
    w, h = ((700, 600), (900, 520))[k]
    scale = max(TEXTURE_PX / w, TEXTURE_PX / h) * rng.uniform(1.0, 1.5)
    x0 = int(rng.integers(0, max(TEXTURE_PX, int(np.ceil(w * scale))) - TEXTURE_PX + 1))
    y0 = int(rng.integers(0, max(TEXTURE_PX, int(np.ceil(h * scale))) - TEXTURE_PX + 1))
    assert params["room_texture"] == {"name": f"p{k}.png", "kind": "image",
                                      "crop": {"scale": scale, "x0": x0, "y0": y0, "of": [w, h]}}
    ceiling, *spots = params["lights"]
    assert ceiling["color"] == rng.uniform(*li.ceiling_color, size=3).tolist()
    assert (ceiling["kind"], ceiling["intensity"]) == ("directional", rng.uniform(*li.ceiling_intensity))
    assert len(spots) == int(rng.integers(2, 3)) == 2
    for spot in spots:
        el, az, d = rng.uniform(*li.spot_elevation_deg), rng.uniform(0, 360), rng.uniform(*li.spot_distance_m)
        color = np.clip(1.0 - rng.uniform(0.0, 0.2, size=3), 0.0, 1.0).tolist()
        irradiance = rng.uniform(*li.spot_intensity)
        assert spot["elevation_deg"] == pytest.approx(el) and spot["azimuth_deg"] == pytest.approx(az)
        assert (spot["kind"], spot["distance_m"], spot["color"], spot["irradiance"]) == ("spot", d, color, irradiance)
        assert spot["intensity"] == pytest.approx(irradiance * d * d) and spot["cone_deg"] == pytest.approx(45.0)
        np.testing.assert_allclose(np.linalg.norm(np.subtract(spot["position"], centres.mean(axis=0))), d)
    assert params["ambient"] == rng.uniform(*li.ambient)


def test_a_distractor_mesh_keeps_its_origin_in_the_params(placed, tmp_path):
    spec, chosen, placement = placed
    model = chosen[0].model
    origin = {"bop_models": "tless/models", "obj_id": 5}
    distractor = dataclasses.replace(model, origin=origin)  # as spec_distractors loads one of a BOP folder
    sc = _spec(tmp_path, distractors={"count": [1, 1], "primitives": [0, 0]}).scenes
    picked = choose_objects(np.random.default_rng(0), sc, [model], [distractor])
    assert [c.origin for c in picked] == [None] * (len(picked) - 1) + [origin]
    assert picked[-1].obj_id is None and picked[-1].mesh is model.mesh
    mixed = chosen[:2] + (picked[-1],)  # two targets and the distractor, standing where placed put them
    _, centres = target_centres(mixed, placement.T_world_from_obj)

    scene, texture = dress_scene(np.random.default_rng(4), spec.scenes, (7, 0), mixed, placement, centres,
                                 Backgrounds(None))  # procedural rooms
    objects = scene_params(0, scene, texture, placement, mixed)["objects"]
    assert [o.get("distractor") for o in objects] == [None, None, origin]
    assert [o["obj_id"] for o in objects] == [model.info.obj_id, model.info.obj_id, None]
    assert "distractor" not in scene_params(0, scene, texture, placement)["objects"][2]  # no origin given


def test_a_primitive_keeps_its_draw_in_the_params(tmp_path):
    """A primitive distractor's kind, sizes and colour, replayed from the scene's generator in
    choose_objects' order, are what its params entry says."""
    spec = _spec(tmp_path, distractors={"primitives": [3, 3]})
    sc, models = spec.scenes, spec_models(spec)
    chosen = choose_objects(np.random.default_rng(5), sc, models, [])
    rng = np.random.default_rng(5)
    for _ in models:
        int(rng.integers(sc.instances[0], sc.instances[1] + 1))  # the instances' count, drawn first
    primitives = [c for c in chosen if c.model is None]
    assert len(primitives) == int(rng.integers(3, 4)) == 3
    for c in primitives:
        mesh, kind, draw = primitive_mesh(rng, sc.distractors.primitive_size_m)
        assert c.origin == draw and c.name == kind == draw["primitive"]
        assert np.array_equal(c.mesh.vertices, mesh.vertices)
