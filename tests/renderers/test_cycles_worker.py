"""The Blender worker (renderers/cycles_worker.py) over its protocol, fed by
the request builders: a material holds for its render only, the index pass
numbers a scene's objects j + 1 and the room 0, a scene's view does not depend
on what the worker drew before, and a request it does not know is an error
that names it. Needs Blender (marker cycles) and pyrender (to read meshes)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from pvnet_data.errors import PvnetDataError
from pvnet_data.generation.materials import Material
from pvnet_data.generation.renderer import Camera, ObjectExtent, object_lamps
from pvnet_data.generation.sampling import Lighting, PointLight
from pvnet_data.generation.scene import Scene, SceneLight, SceneObject, room_surfaces
from pvnet_data.geometry import look_at_R_cam_from_obj, make_T
from pvnet_data.spec.cycles import CyclesSpec

pytestmark = [pytest.mark.gl, pytest.mark.cycles]

W, H = 40, 30
K = np.array([[50.0, 0.0, 19.5], [0.0, 50.0, 14.5], [0.0, 0.0, 1.0]])
SETTINGS = CyclesSpec(samples=2, max_bounces=2, threads=1)


@pytest.fixture(scope="module")
def worker():
    from pvnet_data.renderers import create_renderer

    create_renderer("osmesa", 1).close()  # the OpenGL platform, before pyrender loads OpenGL (the builders read meshes)
    from pvnet_data.renderers.cycles_renderer import BlenderProcess

    process = BlenderProcess(SETTINGS)
    yield process
    process.close()


def _look(d, distance, at=np.zeros(3)):
    d = np.asarray(d, np.float64) / np.linalg.norm(d)
    R = look_at_R_cam_from_obj(d)
    return R, -R @ (at + d * distance)


def test_a_material_holds_for_its_render_only(worker):
    from pvnet_data.renderers.cycles_messages import object_message, object_seed, own_factors, render_message

    box = trimesh.creation.box((0.1, 0.08, 0.06))
    worker.call(*object_message(2, box))
    R, t = _look([0.5, -0.4, 0.7], 0.3)
    camera = Camera.of(K, W, H, R, t, ObjectExtent.of(box).clip_range(R, t))
    lighting = Lighting((PointLight(np.array([0.1, -0.1, 0.0]), np.ones(3), 1.0),), np.full(3, 0.2))

    def render(material=None):
        header, arrays = render_message(2, camera, object_lamps(lighting, R, t), lighting,
                                        object_seed(SETTINGS, 2, camera), own_factors(box), material)
        return worker.call(header, arrays)[1]

    plain = render()
    red = render(Material((1.0, 0.1, 0.1), 0.5, 0.0))
    again = render()
    np.testing.assert_array_equal(again["rgba"], plain["rgba"])  # the mesh's own material is back
    np.testing.assert_array_equal(red["index"], plain["index"])
    on = plain["index"] == 1
    assert on.any() and red["rgba"][on][:, 1].sum() < 0.5 * plain["rgba"][on][:, 1].sum()


def _scene(key, shift=0.0) -> Scene:
    objects = (SceneObject(trimesh.creation.box((0.3, 0.2, 0.25)), make_T(np.eye(3), [shift, 0.0, 0.125])),
               SceneObject(trimesh.creation.icosphere(2, 0.12), make_T(np.eye(3), [0.3, 0.25, 0.12])))
    surfaces = room_surfaces(3.0, 2.0, 0.5, np.full((4, 4, 3), 120, np.uint8), np.ones(3))
    lights = (SceneLight("directional", np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]), np.ones(3), 2.0),
              SceneLight("spot", np.array([1.0, 1.0, 1.5]), np.array([-0.5, -0.5, -0.7]), np.ones(3), 3.0, 0.6))
    return Scene(key, objects, surfaces, lights, np.full(3, 0.2), extent_m=4.0)


def test_scene_views_number_the_objects_and_do_not_depend_on_what_came_before(worker):
    from pvnet_data.renderers.cycles_messages import render_scene_message, scene_message, scene_seed

    a, b = _scene(("a", 0)), _scene(("b", 1), shift=-0.2)
    R, t = _look([0.6, -0.8, 0.7], 1.4, np.array([0.1, 0.1, 0.1]))
    camera = Camera.of(K, W, H, R, t, a.clip_range)

    def view(scene):
        worker.call(*scene_message(scene))
        return worker.call(*render_scene_message(camera, scene_seed(SETTINGS, scene, camera)))[1]

    first = view(a)
    assert set(np.unique(first["index"])) == {0, 1, 2}  # the room 0, objects j + 1
    view(b)  # another scene in between, other objects and lamps
    np.testing.assert_array_equal(view(a)["rgba"], first["rgba"])


def test_a_scene_view_after_an_object_render_has_the_scenes_ambient_light(worker):
    """The worker sets the view layer's collections and the ambient world only when they change (so that
    Cycles keeps its BVH between a scene's views): an object render in another ambient light, between two
    views of a scene, must not leave its light on the scene's next view, and another ambient must show."""
    from pvnet_data.renderers.cycles_messages import (object_message, object_seed, own_factors, render_message,
                                                      render_scene_message, scene_message, scene_seed)

    # No room: its walls keep the world's light out of a scene (only the sun's reaches in: docs/cycles.md)
    a, bright = (dataclasses.replace(_scene(("ambient", k)), surfaces=()) for k in range(2))
    bright.ambient[:] = 0.8
    R, t = _look([0.6, -0.8, 0.7], 1.4, np.array([0.1, 0.1, 0.1]))
    camera = Camera.of(K, W, H, R, t, a.clip_range)
    box = trimesh.creation.box((0.1, 0.08, 0.06))
    worker.call(*object_message(3, box))
    R2, t2 = _look([0.5, -0.4, 0.7], 0.3)
    obj_camera = Camera.of(K, W, H, R2, t2, ObjectExtent.of(box).clip_range(R2, t2))
    lighting = Lighting((PointLight(np.array([0.1, -0.1, 0.0]), np.ones(3), 1.0),), np.full(3, 0.7))

    def view(scene):
        return worker.call(*render_scene_message(camera, scene_seed(SETTINGS, scene, camera)))[1]["rgba"]

    worker.call(*scene_message(a))
    first, again = view(a), view(a)  # a further view: the same camera, Cycles' scene kept
    worker.call(*render_message(3, obj_camera, object_lamps(lighting, R2, t2), lighting,
                                object_seed(SETTINGS, 3, obj_camera), own_factors(box)))
    after = view(a)  # the placed scene shown again, in its own ambient light
    worker.call(*scene_message(bright))
    lit = view(bright)
    np.testing.assert_array_equal(again, first)
    np.testing.assert_array_equal(after, first)
    assert lit[..., :3].mean() > 1.2 * first[..., :3].mean()


def test_an_unknown_request_is_an_error_that_names_it(worker):
    with pytest.raises(PvnetDataError, match="unknown request 'paint'"):
        worker.call({"op": "paint"})
    assert worker.call({"op": "init", **SETTINGS.model_dump(mode="json")})[0] == {"ok": True}  # and it goes on
