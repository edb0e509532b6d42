"""Physically placed scenes: labels against ray casting, the camera's rules,
the same samples whatever the workers, bad input, the BOP export."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
import yaml

from pvnet_data import open_dataset, render_dataset
from pvnet_data.errors import SpecError
from pvnet_data.geometry import make_T
from pvnet_data.spec import load_spec

from conftest import tiny_spec_dict

pytestmark = [pytest.mark.gl, pytest.mark.physics, pytest.mark.slow]  # a scene data set: physics and renders, minutes

SCENES = {"count": 2, "views": 3, "instances": [2, 2], "distractors": {"primitives": [1, 2]},
          "room": {"size_m": 1.0, "height_m": 1.0}, "spawn_size_m": 0.25,
          "cameras": {"distance_m": [0.35, 0.5], "elevation_deg": [35, 80], "min_distance_m": 0.15}}


@pytest.fixture(scope="module", autouse=True)
def _pybullet():
    pytest.importorskip("pybullet", reason="scenes drop objects with pybullet: pip install '.[scenes]'")


def scene_spec(tmp, name="scenes", cycles_samples=None, **scenes):
    """A tiny scenes spec (``SCENES`` changed by ``scenes``); rendered by Cycles
    at ``cycles_samples`` samples a pixel when given."""
    spec = tiny_spec_dict(tmp / name, **{"renders.count": 0, "output.shard_size": 3})
    spec["scenes"] = {**SCENES, **scenes}
    if cycles_samples is not None:
        spec["renders"]["renderer"] = "cycles"
        spec["cycles"] = {"samples": cycles_samples, "max_bounces": 2}
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return load_spec(path)


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    from pvnet_data.renderers import RendererFactory

    tmp = tmp_path_factory.mktemp("scenes")
    spec = scene_spec(tmp)
    root = render_dataset(spec, RendererFactory.for_spec(spec, "osmesa", 1), workers=2, progress=False)
    return spec, root


def test_labels_agree_with_ray_casting(scenes):
    """Each stored mask is where ray casting the same scene (rebuilt from its
    seed) sees that instance, up to boundary pixels; the depth is the ray's."""
    from pvnet_data.generation.scenes import scene_context
    from pvnet_data.renderers import RendererFactory
    from raycast import raycast_scene

    spec, root = scenes
    ds = open_dataset(root)
    ctx = scene_context(spec, RendererFactory.for_spec(spec, "osmesa", 1))
    checked = 0
    for i in range(len(ds)):
        s = ds[i]
        p = s["params"]
        setup = ctx.setup(p["scene"])
        R, t = np.asarray(p["cam_R_w2c"]), np.asarray(p["cam_t_w2c"])
        ids, z = raycast_scene(setup.scene, R, t, s["K"], 160, 120)
        hit = z > 0
        both = hit & (s["depth"] > 0)
        assert np.count_nonzero(hit ^ (s["depth"] > 0)) <= 0.002 * hit.size  # the room fills the view
        assert np.quantile(np.abs(s["depth"][both] - z[both]), 0.99) < 2e-3
        assert s["instances"], "a sample with no visible target is never stored"
        for k, (inst, j) in enumerate(zip(s["instances"], p["instance_objects"])):
            mine, truth = s["mask"] == k + 1, ids == j + 1
            union = np.count_nonzero(mine | truth)
            assert np.count_nonzero(mine ^ truth) <= max(3, 0.08 * union), (i, k)
            T = make_T(R, t) @ np.asarray(p["objects"][j]["T_world_from_obj"])
            np.testing.assert_allclose(inst["R"], T[:3, :3], atol=1e-12)
            np.testing.assert_allclose(inst["t"], T[:3, 3], atol=1e-12)
            assert inst["px_count_visib"] == np.count_nonzero(mine) <= inst["px_count_all"]
            checked += 1
    assert checked >= len(ds)


def test_cameras_keep_their_rules(scenes):
    spec, root = scenes
    ds = open_dataset(root)
    room, cams = spec.scenes.room, spec.scenes.cameras
    for i in range(len(ds)):
        s = ds[i]
        p, camera = s["params"], s["scene_camera"]  # the camera typed, kept in the params' keys of old
        R, t = camera.R_cam_from_world, camera.t_cam_from_world
        assert R.tolist() == p["cam_R_w2c"] and t.tolist() == p["cam_t_w2c"]
        assert camera.view_redraws == p["view_redraws"] == sum(p["redrawn_because"].values())
        centre = -R.T @ t
        assert np.all(np.abs(centre[:2]) < room.size_m / 2) and 0 < centre[2] < room.height_m
        assert cams.distance_m[0] - 1e-9 <= np.linalg.norm(centre - np.asarray(p["poi"])) <= cams.distance_m[1] + 1e-9
        for o in p["objects"]:  # no object's centre nearer than the minimum (its hull is checked in the part)
            assert np.linalg.norm(np.asarray(o["T_world_from_obj"])[:3, 3] - centre) >= cams.min_distance_m
        assert p["view"] == i % spec.scenes.views and p["scene"] == i // spec.scenes.views
    from pvnet_data.reports.inspect import inspect_dataset

    redrawn = sum(ds[i]["scene_camera"].view_redraws for i in range(len(ds)))  # inspect counts the typed field
    assert f"{redrawn} view{'s' if redrawn != 1 else ''} drawn again" in inspect_dataset(root)


def test_the_same_shards_whatever_the_workers(scenes, tmp_path):
    from pvnet_data.renderers import RendererFactory

    spec, root = scenes
    one = render_dataset(scene_spec(tmp_path), RendererFactory.for_spec(spec, "osmesa", 1), workers=1,
                         progress=False)
    read = lambda r: {s["file"]: s["sha256"] for s in json.loads((r / "dataset.json").read_text())["parts"]["scenes"]["shards"]}  # noqa: E731
    assert read(one) == read(root) and len(read(root)) == 2


def test_bop_export_has_a_scene_per_placed_scene_and_the_camera_in_it(scenes, tmp_path):
    from pvnet_data import export_bop
    from pvnet_data.renderers import RendererFactory

    spec, root = scenes
    out = export_bop(root, tmp_path / "bop", RendererFactory("osmesa", 1), progress=False)
    ds = open_dataset(root)
    for scene_id in (1, 2):
        camera = json.loads((out / "train" / f"{scene_id:06d}" / "scene_camera.json").read_text())
        gt = json.loads((out / "train" / f"{scene_id:06d}" / "scene_gt.json").read_text())
        assert len(camera) == spec.scenes.views
        for key, cam in camera.items():
            p = ds[int(key)]["params"]
            assert p["scene"] == scene_id - 1
            R_w2c = np.asarray(cam["cam_R_w2c"]).reshape(3, 3)
            t_w2c = np.asarray(cam["cam_t_w2c"])
            for inst, j in zip(gt[key], p["instance_objects"]):  # model to camera = world to camera after model to world
                T_wo = np.asarray(p["objects"][j]["T_world_from_obj"])
                np.testing.assert_allclose(np.asarray(inst["cam_R_m2c"]).reshape(3, 3), R_w2c @ T_wo[:3, :3],
                                           atol=1e-9)
                np.testing.assert_allclose(inst["cam_t_m2c"], R_w2c @ (T_wo[:3, 3] * 1000) + t_w2c, atol=1e-6)


def test_a_texture_folder_without_images_or_material_sets_is_named(tmp_path):
    from pvnet_data.renderers import RendererFactory

    (tmp_path / "textures").mkdir()
    (tmp_path / "textures" / "notes.txt").write_text("no images here")
    spec = scene_spec(tmp_path, room={"size_m": 1.0, "textures_dir": str(tmp_path / "textures")})
    with pytest.raises(SpecError, match=rf"^{spec.source}: scenes\.room\.textures_dir: expected jpg or png images, "
                                        r"or PBR material sets \(a subfolder each, .*found neither"):
        render_dataset(spec, RendererFactory.for_spec(spec, "osmesa", 1), workers=1, progress=False)


def test_objects_that_cannot_fit_name_the_scene_settings(tmp_path):
    from pvnet_data.renderers import RendererFactory

    spec = scene_spec(tmp_path, distractors={"primitives": [64, 64], "primitive_size_m": [0.1, 0.12]},
                      room={"size_m": 0.3, "height_m": 1.0}, spawn_size_m=0.3)
    with pytest.raises(SpecError, match=r"scenes\.room\.size_m: .*scene 0: 66 objects"):
        render_dataset(spec, RendererFactory.for_spec(spec, "osmesa", 1), workers=1, progress=False)


def test_a_flat_distractor_mesh_is_named(tmp_path):
    from pvnet_data.errors import ModelError
    from pvnet_data.renderers import RendererFactory

    (tmp_path / "flat").mkdir()
    sheet = trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0.05, 0.05, 0], [0, 0.05, 0]], [[0, 1, 2], [0, 2, 3]])
    sheet.export(tmp_path / "flat" / "sheet.ply")
    spec = scene_spec(tmp_path, distractors={"dir": str(tmp_path / "flat"), "count": [1, 1], "primitives": [0, 0]})
    with pytest.raises(ModelError, match="sheet"):
        render_dataset(spec, RendererFactory.for_spec(spec, "osmesa", 1), workers=1, progress=False)


def test_the_objects_stay_put_in_every_view_of_their_scene(scenes):
    """The scene frame is one frame: every view of a scene holds the same object
    poses, and each annotated instance's pose, taken back to the world by its
    view's camera, is that object's."""
    spec, root = scenes
    ds = open_dataset(root)
    by_scene: dict = {}
    for i in range(len(ds)):
        s = ds[i]
        p = s["params"]
        first = by_scene.setdefault(p["scene"], p["objects"])
        assert p["objects"] == first
        R_w2c = np.asarray(p["cam_R_w2c"])
        t_w2c = np.asarray(p["cam_t_w2c"])
        for inst, j in zip(s["instances"], p["instance_objects"]):
            T_wo = np.asarray(first[j]["T_world_from_obj"])
            np.testing.assert_allclose(R_w2c.T @ inst["R"], T_wo[:3, :3], atol=1e-9)
            np.testing.assert_allclose(R_w2c.T @ (inst["t"] - t_w2c), T_wo[:3, 3], atol=1e-9)
    assert len(by_scene) == spec.scenes.count


def test_a_bop_export_of_scenes_imports_back_to_the_source(scenes, tmp_path):
    from pvnet_data import ImportSettings, export_bop, import_dataset
    from pvnet_data.renderers import RendererFactory

    spec, root = scenes
    bop = export_bop(root, tmp_path / "bop", RendererFactory("osmesa", 1), progress=False)
    back = open_dataset(import_dataset(ImportSettings("bop", bop, tmp_path / "back", split="train"),
                                       RendererFactory("osmesa", 1), progress=False))
    src = open_dataset(root)
    assert len(back) == len(src)
    got = {b["params"]["source"]: b for b in (back[i] for i in range(len(back)))}
    for i in range(len(src)):
        s = src[i]
        b = got[f"train/{s['params']['scene'] + 1:06d}/{i:06d}"]
        np.testing.assert_allclose(b["K"], s["K"], atol=1e-9)
        assert [x["obj_id"] for x in b["instances"]] == [x["obj_id"] for x in s["instances"]]
        for x, y in zip(b["instances"], s["instances"]):
            np.testing.assert_allclose(x["R"], y["R"], atol=1e-9)
            np.testing.assert_allclose(x["t"], y["t"], atol=1e-9)
        # BOP's visible masks are depth-based (15 mm tolerance): equal to ours up to contact pixels.
        differ = np.count_nonzero((b["mask"] > 0) != (s["mask"] > 0))
        assert differ <= 0.02 * max(1, np.count_nonzero(s["mask"] > 0)), (i, differ)
        np.testing.assert_allclose(b["depth"], s["depth"], atol=1e-4)  # BOP stores 0.1 mm steps
        # The camera in the scene's frame comes back (scene_camera.json's mm, our metres).
        np.testing.assert_allclose(b["params"]["cam_R_w2c"], s["params"]["cam_R_w2c"], atol=1e-12)
        np.testing.assert_allclose(b["params"]["cam_t_w2c"], s["params"]["cam_t_w2c"], atol=1e-12)


# --- placements that do not come to rest (issue 28) ---------------------------------

def bumpy_objects(tmp):
    """Issue 28's reproducer as objects of a spec: a bumpy, nearly round convex
    object and a squashed copy (tests/generation/test_physics.py)."""
    from test_physics import bumpy_meshes

    objects = []
    for k, (mesh, name) in enumerate(zip(bumpy_meshes(), ("bumpy", "squashed"))):
        mesh.export(tmp / f"{name}.ply")
        objects.append({"id": k + 1, "name": name, "mesh": str(tmp / f"{name}.ply"), "units": "m"})
    return objects


def bumpy_spec(tmp, name, count):
    """Tiny dropped scenes of the bumpy objects, one view each, as in the issue
    (seed 3, 1 or 2 instances of each, no primitives, the default room)."""
    spec = tiny_spec_dict(tmp / name, **{"renders.count": 0, "output.shard_size": 25, "seed": 3})
    spec["objects"] = bumpy_objects(tmp)
    spec["camera"] = {"width": 64, "height": 48, "K": [[57.2, 0, 32.1], [0, 57.4, 24.2], [0, 0, 1]]}
    spec["scenes"] = {"count": count, "views": 1, "instances": [1, 2], "distractors": {"primitives": [0, 0]},
                      "lights": {"shadows": False}}
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return load_spec(path)


def test_many_bumpy_scenes_all_come_to_rest_the_same_whatever_the_workers(tmp_path):
    """100 dropped scenes of the reproducer that stopped the issue's run at
    scene 88 ('the 3 objects were still moving after 4800 physics steps'):
    the run finishes, every scene at rest, the same bytes with 1 and 2 workers.
    (benchmarks/scenes_settle.py runs 1,000.)"""
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.reports.inspect import inspect_dataset

    roots = []
    for workers in (1, 2):
        spec = bumpy_spec(tmp_path, f"w{workers}", 100)
        roots.append(render_dataset(spec, RendererFactory.for_spec(spec, "osmesa", 1), workers=workers,
                                    progress=False))
    read = lambda r: json.loads((r / "dataset.json").read_text())["parts"]["scenes"]  # noqa: E731
    one, two = read(roots[0]), read(roots[1])
    assert [s["sha256"] for s in one["shards"]] == [s["sha256"] for s in two["shards"]] and len(one["shards"]) == 4
    ds = open_dataset(roots[0])
    params = [ds[i]["params"] for i in range(len(ds))]
    assert len(params) >= 95, "views skipped: the scenes test little"
    assert all(p["at_rest"] and p["physics_steps"] < 4800 for p in params)
    assert all(p["placement_attempts"] >= 1 for p in params)
    assert {p["scene"] for p in params} >= {88}
    assert "placements drawn again in" in inspect_dataset(roots[0])


def _context(tmp_path, **scenes):
    from pvnet_data.generation.scenes import scene_context
    from pvnet_data.renderers import RendererFactory

    spec = scene_spec(tmp_path, **scenes)
    return scene_context(spec, RendererFactory.for_spec(spec, "osmesa", 1))


def test_a_scene_that_does_not_come_to_rest_is_placed_again_from_its_own_seed(tmp_path, monkeypatch):
    """A placement still moving at the end is drawn again from a generator of
    the scene's seed and the attempt alone: the same in every context, counted
    in the params; the run goes on."""
    from pvnet_data.generation import scene_setup as part
    from pvnet_data.generation.physics import SettledScene

    first = _context(tmp_path).setup(0)
    assert first.params["placement_attempts"] == 1
    real, calls = part.settle, []

    def moving_once(shapes, room, rng, *args, **kwargs):
        calls.append(rng)
        settled = real(shapes, room, rng, *args, **kwargs)
        return SettledScene(settled.T_world_from_obj, 4800, False) if len(calls) == 1 else settled

    monkeypatch.setattr(part, "settle", moving_once)
    again = _context(tmp_path).setup(0)
    assert again.params["placement_attempts"] == 2 and again.params["at_rest"]
    poses = lambda su: [o["T_world_from_obj"] for o in su.params["objects"]]  # noqa: E731
    assert poses(again) != poses(first)
    calls.clear()
    assert poses(_context(tmp_path).setup(0)) == poses(again)  # deterministic
    # The rest of the scene is drawn as it was, from the scene's generator: materials, texture, lights
    # (placed about the targets, wherever they came to rest).
    keep = lambda su: ([(o["color_scale"], o["roughness"]) for o in su.params["objects"]],  # noqa: E731
                       su.params["texture"], [(light["color"], light["intensity"]) for light in su.params["lights"]])
    assert keep(again) == keep(first)


def test_a_scene_that_never_comes_to_rest_stops_the_command_naming_the_setting(tmp_path, monkeypatch):
    from pvnet_data.generation import scene_setup as part
    from pvnet_data.generation.physics import SettledScene

    real = part.settle
    monkeypatch.setattr(part, "settle", lambda *a, **k: SettledScene(real(*a, **k).T_world_from_obj, 4800, False))
    with pytest.raises(SpecError, match=r"scenes\.placement: scene 0: none of 8 placements of its \d+ objects could "
                                        r"be used \(still moving after 4800 physics steps: 8\)"):
        _context(tmp_path).setup(0)

    def through_the_ceiling(*a, **k):
        settled = real(*a, **k)
        T = settled.T_world_from_obj.copy()
        T[:, 2, 3] += 5.0
        return SettledScene(T, settled.steps, True)

    monkeypatch.setattr(part, "settle", through_the_ceiling)
    with pytest.raises(SpecError, match=r"scenes\.room\.height_m: .*the pile rises through the ceiling: 8"):
        _context(tmp_path).setup(0)


def test_upright_with_no_free_place_this_time_is_placed_again(tmp_path, monkeypatch):
    from pvnet_data.generation import scene_setup as part
    from pvnet_data.generation.physics import PlacementFailed

    real, calls = part.settle, []

    def crowded_once(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            raise PlacementFailed(None, "room.spawn_size_m", "no free place for object 3")
        return real(*args, **kwargs)

    monkeypatch.setattr(part, "settle", crowded_once)
    setup = _context(tmp_path, placement="upright").setup(0)
    assert setup.params["placement_attempts"] == 2 and len(calls) == 2
    monkeypatch.setattr(part, "settle", lambda *a, **k: (_ for _ in ()).throw(
        PlacementFailed(None, "room.spawn_size_m", "no free place")))
    with pytest.raises(SpecError, match=r"scenes\.spawn_size_m: scene 0: none of 8 placements .*\(no free place "
                                        r"upright: 8\); fewer scenes\.instances or distractors, or a larger "
                                        r"scenes\.spawn_size_m"):
        _context(tmp_path, placement="upright").setup(0)


def _bop_distractor_views(tmp_path, **scenes) -> list:
    """The views of scenes of one target with three distractors of tests/tiny_bop.py's
    BOP models folder each (no primitives), rendered; each view with a tally of its
    distractors' pixels (tiny_bop.tally_distractor, their poses from its params),
    which also checks that none of them is annotated: ``(views, tally)``."""
    from pvnet_data.renderers import RendererFactory
    from tiny_bop import tally_distractor, write_bop_models

    write_bop_models(tmp_path / "bop" / "models")
    spec = scene_spec(tmp_path, instances=[1, 1],
                      distractors={"bop_models": "bop/models", "count": [3, 3], "primitives": [0, 0]}, **scenes)
    ds = open_dataset(render_dataset(spec, RendererFactory.for_spec(spec, "osmesa", 1), workers=1, progress=False)
                      / "scenes")
    views, tally = [ds[i] for i in range(len(ds))], {}
    for s in views:
        p = s["params"]
        T_cam_from_world = make_T(np.asarray(p["cam_R_w2c"]), np.asarray(p["cam_t_w2c"]))
        for o in (o for o in p["objects"] if o["obj_id"] is None):
            T = T_cam_from_world @ np.asarray(o["T_world_from_obj"])
            tally_distractor(tally, s, o["distractor"]["obj_id"], T[:3, :3], T[:3, 3])
    return views, tally


def test_bop_distractors_drop_in_their_colours_and_are_never_annotated(tmp_path):
    """Distractors from a BOP models folder (tests/tiny_bop.py: a box with
    vertex colours, a textured one) drop with the targets: each view's params
    name their BOP object and folder, and where one shows (its pose from the
    params, ray cast) its pixels have its PLY's colours, side by side, and are
    no target's."""
    from tiny_bop import assert_drawn_in_their_colours

    views, tally = _bop_distractor_views(tmp_path, count=2, views=4)
    for s in views:
        p = s["params"]
        distractors = [o["distractor"] for o in p["objects"] if o["obj_id"] is None]
        assert len(distractors) == 3 and {i["obj_id"] for i in s["instances"]} == {1}
        assert all(p["objects"][j]["obj_id"] == 1 for j in p["instance_objects"])
        assert all(d == {"bop_models": "bop/models", "obj_id": d["obj_id"]} and d["obj_id"] in (1, 2)
                   for d in distractors)
    assert len(views) >= 6
    assert_drawn_in_their_colours(tally)


@pytest.mark.cycles
def test_bop_distractors_keep_their_colours_under_cycles(tmp_path):
    """The same BOP distractors (tests/tiny_bop.py) in a scene path traced by
    Cycles: their vertex colours and texture reach Blender (a PLY's texture
    through its UVs), side by side where ray casting puts them."""
    from tiny_bop import assert_drawn_in_their_colours

    _, tally = _bop_distractor_views(tmp_path, count=1, views=3, cycles_samples=8)
    assert_drawn_in_their_colours(tally)


def test_pbr_rooms_and_bop_distractors_give_the_same_shards_whatever_the_workers(tmp_path):
    """A spec with this issue's new parts, PBR room sets and a BOP distractor folder beside
    primitives, makes the same shard bytes with 1 worker and with 2 (which share the shards
    out by timing), and its params record the set and the distractors each scene drew."""
    from pvnet_data.renderers import RendererFactory

    from pbr_sets import write_set
    from tiny_bop import write_bop_models

    write_set(tmp_path / "tex", "Bricks051", roughness=64, normal=(150, 128, 240))
    write_set(tmp_path / "tex", "Wood002", color=(20, 200, 30), metallic=40)
    write_bop_models(tmp_path / "bop" / "models")
    parts = {"count": 3, "views": 2, "room": {**SCENES.get("room", {}), "textures_dir": "tex"},
             "distractors": {"bop_models": "bop/models", "count": [1, 2], "primitives": [1, 1]}}
    shards = {}
    for workers in (1, 2):
        spec = scene_spec(tmp_path, name=f"w{workers}", **parts)
        root = render_dataset(spec, RendererFactory.for_spec(spec, "osmesa", 1), workers=workers, progress=False)
        shards[workers] = {s["file"]: s["sha256"]
                           for s in json.loads((root / "dataset.json").read_text())["parts"]["scenes"]["shards"]}
        ds = open_dataset(root / "scenes")
        params = [ds[i]["params"] for i in range(len(ds))]
    assert shards[1] == shards[2] and len(shards[1]) == 2
    assert {p["room_texture"]["name"] for p in params} <= {"Bricks051", "Wood002"}
    assert all(p["room_texture"]["kind"] == "pbr" for p in params)
    for p in params:
        drawn = [o["distractor"] for o in p["objects"] if o["obj_id"] is None]
        assert sum("bop_models" in d for d in drawn) in (1, 2) and sum("primitive" in d for d in drawn) == 1
