"""The requests to the Blender worker (renderers/cycles_messages.py), built
from the render values: what they carry is checked against what it should
mean (lamps back in the camera frame, power in watts, materials on known
factors, every ``cycles:`` field reaching Blender's settings), without Blender;
the builders that read a mesh as pyrender does need pyrender (marker gl)."""

from __future__ import annotations

import ast
import hashlib

import numpy as np
import pytest
import trimesh

from pvnet_data.generation.materials import Factors, Material
from pvnet_data.generation.renderer import Camera, object_lamps
from pvnet_data.generation.sampling import Lighting, PointLight
from pvnet_data.geometry import look_at_R_cam_from_obj
from pvnet_data.renderers.cycles_messages import (CLOSE, init_message, object_seed, render_message,
                                                  render_scene_message, scene_seed)
from pvnet_data.spec.cycles import CyclesSpec

from conftest import REPO

K = np.array([[100.0, 0.0, 31.5], [0.0, 120.0, 24.25], [0.0, 0.0, 1.0]])


def _pose():
    d = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R = look_at_R_cam_from_obj(d)
    return R, -R @ (d * 0.6)


def test_init_carries_every_cycles_field_by_its_name():
    settings = CyclesSpec(samples=7, threads=3, device="cpu", lamp_radius_m=0.02)
    header, arrays = init_message(settings)
    assert header.pop("op") == "init" and arrays == {}
    assert header == {name: getattr(settings, name) for name in CyclesSpec.model_fields}
    assert CLOSE == {"op": "close"}


def _subscripted(fn: ast.FunctionDef, name: str) -> set[str]:
    """The constant keys ``name[...]`` is read with in ``fn``, and those of tuples a loop reads it with."""
    keys = set()
    for node in ast.walk(fn):
        if isinstance(node, ast.Subscript) and isinstance(node.value, ast.Name) and node.value.id == name:
            if isinstance(node.slice, ast.Constant):
                keys.add(node.slice.value)
        if isinstance(node, ast.For) and isinstance(node.iter, ast.Tuple):
            keys |= {e.value for e in node.iter.elts if isinstance(e, ast.Constant)}
    return keys


def test_blender_applies_every_cycles_field_and_reads_no_other():
    """Read from the Blender side's source (it runs only in Blender's Python):
    cycles_bpy.configure_cycles and Worker.init read exactly the spec's fields
    but the seed, which comes with each render."""
    def function(path, name):
        return next(n for n in ast.walk(ast.parse((REPO / "renderers" / path).read_text()))
                    if isinstance(n, ast.FunctionDef) and n.name == name)

    read = _subscripted(function("cycles_bpy.py", "configure_cycles"), "settings") | \
        _subscripted(function("cycles_worker.py", "init"), "h")
    assert read == set(CyclesSpec.model_fields) - {"seed"}


def test_a_render_request_carries_the_values_as_they_mean():
    R, t = _pose()
    camera = Camera.of(K, 64, 48, R, t, (0.25, 0.95))
    lighting = Lighting((PointLight(np.array([0.1, -0.2, 0.05]), np.array([1.0, 0.9, 0.8]), 2.0),
                         PointLight(np.array([-0.3, 0.0, 0.2]), np.ones(3), 0.5)), np.full(3, 0.25))
    own = [Factors(np.array([0.5, 0.8, 1.0, 1.0]), 0.6, 0.1), Factors(np.ones(4), 1.0, 1.0)]
    header, arrays = render_message(3, camera, object_lamps(lighting, R, t), lighting, 1234, own,
                                    Material((2.0, 0.5, 1.0), 0.2, None))
    assert header["op"] == "render" and header["obj_id"] == 3 and header["seed"] == 1234 and arrays == {}
    cam = header["camera"]
    np.testing.assert_array_equal(cam["K"], K)
    assert (cam["width"], cam["height"], cam["near"], cam["far"]) == (64, 48, 0.25, 0.95)
    for lamp, light in zip(header["lights"], lighting.lights):
        # the lamp in the object frame is where the light is in the camera's: R p + t
        np.testing.assert_allclose(np.asarray(cam["R"]) @ lamp["position"] + cam["t"], light.position_cam, atol=1e-12)
        assert lamp["power"] == pytest.approx(4 * np.pi * light.intensity)  # W from cd: 4 pi
        assert lamp["color"] == light.color.tolist()
    assert header["ambient"] == [0.25] * 3
    assert header["primitives"] == [{"base_color": [1.0, 0.4, 1.0], "roughness": 0.2, "metallic": 0.1},
                                    {"base_color": [1.0, 0.5, 1.0], "roughness": 0.2, "metallic": 1.0}]
    plain, _ = render_message(3, camera, [], lighting, 1234, own)
    assert "primitives" not in plain and plain["lights"] == []  # its own material: the worker's as sent

    env = Lighting((), np.zeros(3), np.full((4, 6, 3), 7, np.uint8), 0.5)
    header, arrays = render_message(3, camera, [], env, 1, own)
    assert header["environment_strength"] == 0.5 and arrays["environment"].shape == (4, 6, 3)


def _old_seed(base, *parts) -> int:
    """The seed as the backend has always drawn it: cycles.seed plus a 4-byte blake2b of the parts."""
    h = hashlib.blake2b(digest_size=4)
    for part in parts:
        h.update(np.ascontiguousarray(part, np.float64).tobytes())
    return (int.from_bytes(h.digest(), "little") + int(base)) % (2**31)


def test_seeds_are_the_digest_of_what_is_drawn():
    R, t = _pose()
    camera = Camera.of(K, 64, 48, R, t, (0.1, 1.0))
    settings = CyclesSpec(seed=5)
    assert object_seed(settings, 2, camera) == _old_seed(5, [2, 64, 48], R, t, K)
    assert object_seed(settings, 2, camera) != object_seed(settings, 3, camera)
    moved = Camera.of(K, 64, 48, R, t + [0.0, 0.0, 1e-9], (0.1, 1.0))
    assert object_seed(settings, 2, moved) != object_seed(settings, 2, camera)

    class Scene:
        key = (1, "scene", 4)

    key = float(int.from_bytes(hashlib.blake2b(repr(Scene.key).encode(), digest_size=6).digest(), "little"))
    assert scene_seed(settings, Scene, camera) == _old_seed(5, [key, 64, 48], R, t, K)
    header, arrays = render_scene_message(camera, 9)
    assert header["op"] == "render_scene" and header["seed"] == 9 and header["camera"]["far"] == 1.0


@pytest.mark.gl
def test_object_and_scene_requests_read_the_mesh_as_pyrender_does():
    from pvnet_data.renderers import create_renderer

    create_renderer("osmesa", 1).close()  # the OpenGL platform, before pyrender loads OpenGL
    from pvnet_data.generation.scene import Scene, SceneLight, SceneObject, room_surfaces
    from pvnet_data.renderers.cycles_messages import object_message, scene_message

    box = trimesh.creation.box((0.1, 0.2, 0.3))
    box.visual = trimesh.visual.ColorVisuals(box, vertex_colors=np.tile([255, 128, 0, 255], (len(box.vertices), 1)))
    header, arrays = object_message(4, box)
    assert header["op"] == "object" and header["obj_id"] == 4 and len(header["primitives"]) == 1
    # the vertex colours as linear floats for the shader, times a white factor
    assert arrays["p0_positions"].shape[1] == 3 and arrays["p0_color"].shape[0] == len(arrays["p0_positions"])
    own = header["primitives"][0]

    texture = np.full((4, 4, 3), 90, np.uint8)
    surfaces = room_surfaces(4.0, 2.5, 0.5, texture, np.array([1.0, 0.5, 0.25]))
    lights = (SceneLight("directional", np.zeros(3), np.array([0.0, 0.0, -1.0]), np.ones(3), 3.0),
              SceneLight("spot", np.array([0.0, 1.0, 2.0]), np.array([0.0, -0.4, -0.9]), np.ones(3), 2.0, 0.4))
    material = Material((0.5, 1.0, 2.0), 0.3, 0.7)
    scene = Scene((0, 1), (SceneObject(box, np.eye(4), material),), surfaces, lights, np.full(3, 0.1))
    header, arrays = scene_message(scene)
    (obj,) = header["objects"]
    assert obj["primitives"] == [{"base_color": [min(1.0, c * s) for c, s in zip(own["base_color"], (0.5, 1.0, 2.0))],
                                  "roughness": 0.3, "metallic": 0.7}]
    assert [s["emissive"] for s in header["surfaces"]] == [False] * 5 + [True]
    assert header["surfaces"][0]["material"] == {"base_color": [1.0, 1.0, 1.0], "roughness": 0.9, "metallic": 0.0}
    assert header["surfaces"][-1]["glow"] == pytest.approx([1.0, 0.5, 0.25], abs=1 / 255)
    assert [l["power"] for l in header["lights"]] == [3.0, pytest.approx(8 * np.pi)]  # lux; W = 4 pi cd
    np.testing.assert_array_equal(arrays["s0_texture"], texture)


def test_a_pbr_room_s_maps_go_with_its_lit_surfaces_only():
    """A room of a PBR set: each lit surface's roughness, normal and metallic
    maps travel as its arrays, its factors 1 where a map stands for the
    constant; the glowing ceiling has none; a room of an image has no maps."""
    from pvnet_data.generation.scene import Scene, room_surfaces
    from pvnet_data.renderers.cycles_messages import ROOM_MAPS, scene_message

    texture = np.full((8, 8, 3), 90, np.uint8)
    maps = {"roughness_map": np.full((8, 8), 64, np.uint8), "normal_map": np.full((8, 8, 3), (150, 128, 240), np.uint8)}
    header, arrays = scene_message(Scene((0, 2), (), room_surfaces(4.0, 2.5, 0.5, texture, np.ones(3), maps), ()))
    assert header["surfaces"][0]["material"] == {"base_color": [1.0, 1.0, 1.0], "roughness": 1.0, "metallic": 0.0}
    for s in range(5):
        np.testing.assert_array_equal(arrays[f"s{s}_roughness"], maps["roughness_map"])
        np.testing.assert_array_equal(arrays[f"s{s}_normal"], maps["normal_map"])
        assert f"s{s}_metallic" not in arrays
    assert not any(k.startswith("s5_") and k[3:] in ROOM_MAPS for k in arrays)
    _, plain = scene_message(Scene((0, 3), (), room_surfaces(4.0, 2.5, 0.5, texture, np.ones(3)), ()))
    assert not any(k.split("_", 1)[1] in ROOM_MAPS for k in plain)
