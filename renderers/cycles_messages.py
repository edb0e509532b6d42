"""The requests pvnet-data sends its Blender worker (:mod:`renderers.cycles_worker`),
one builder per message, each from the render values of
:mod:`pvnet_data.generation.renderer` and :mod:`pvnet_data.generation.scene`:
what the worker is told is what every backend draws, with nothing derived
again on the way (the materials applied, the lamps' power in watts, the
camera's depth range are the values'). Each builder returns ``(header,
arrays)`` for :func:`renderers.cycles_protocol.write_message`.

``init``
    :func:`init_message`: the :class:`~pvnet_data.spec.cycles.CyclesSpec`,
    every field of it by its own name (``threads`` made a count already).
``object``
    :func:`object_message`: a mesh's primitives as pyrender reads them (so
    that both backends get the same geometry and colours) and their own
    :class:`~pvnet_data.generation.materials.Factors`.
``render``
    :func:`render_message`: one object, its camera, lamps in its frame, the
    ambient and environment light, its primitives' factors in this render's
    material (none: the mesh's own), the seed.
``scene``
    :func:`scene_message`: a placed scene's objects (in their materials),
    the room's surfaces (with a PBR set's maps, :data:`ROOM_MAPS`) and the lights.
``render_scene``
    :func:`render_scene_message`: the kept scene from a camera.
``close``
    :data:`CLOSE`.

Seeds: :func:`object_seed` and :func:`scene_seed` (``cycles.seed`` plus a
digest of what is drawn).
"""

from __future__ import annotations

import hashlib

import numpy as np

from pvnet_data.generation.materials import Factors, Material, apply_material, texture_bytes
from pvnet_data.generation.renderer import Camera, Lighting, ObjectLamp
from pvnet_data.generation.scene import Scene
from pvnet_data.spec.cycles import CyclesSpec

__all__ = ["CLOSE", "ROOM_MAPS", "camera_header", "init_message", "object_message", "object_seed", "own_factors",
           "render_message", "render_scene_message", "scene_message", "scene_seed"]

#: The request that ends the worker.
CLOSE = {"op": "close"}
#: The maps of a room surface from a PBR set (:class:`~pvnet_data.generation.scene.SceneSurface`'s
#: ``*_map``), sent as the arrays ``s{k}_roughness``, ``s{k}_normal``, ``s{k}_metallic`` where it has them.
ROOM_MAPS = ("roughness", "normal", "metallic")


def init_message(settings: CyclesSpec) -> tuple[dict, dict]:
    """The ``init`` request: every field of ``settings`` as the spec names it."""
    return {"op": "init", **settings.model_dump(mode="json")}, {}


def _primitives(mesh):
    import pyrender

    return pyrender.Mesh.from_trimesh(mesh, smooth=True).primitives


def own_factors(mesh) -> list[Factors]:
    """The factors of each of ``mesh``'s primitives, as pyrender reads them."""
    return [Factors.of(p.material) for p in _primitives(mesh)]


def _primitive_arrays(primitives, prefix: str) -> dict:
    """pyrender primitives' geometry, vertex colours and textures, by name."""
    arrays = {}
    for k, p in enumerate(primitives):
        key = f"{prefix}p{k}_"
        arrays[key + "positions"] = np.asarray(p.positions, np.float32)
        arrays[key + "indices"] = np.asarray(p.indices, np.int32)
        if p.normals is not None:
            arrays[key + "normals"] = np.asarray(p.normals, np.float32)
        if p.color_0 is not None:
            arrays[key + "color"] = np.asarray(p.color_0, np.float32)
        texture = getattr(p.material, "baseColorTexture", None)
        if texture is not None and p.texcoord_0 is not None:
            arrays[key + "uv"] = np.asarray(p.texcoord_0, np.float32)
            arrays[key + "texture"] = texture_bytes(texture.source)
    return arrays


def object_message(obj_id: int, mesh) -> tuple[dict, dict]:
    """The ``object`` request: ``mesh`` kept by the worker as ``obj_id``, in its own material."""
    primitives = _primitives(mesh)
    heads = [Factors.of(p.material).params() for p in primitives]
    return {"op": "object", "obj_id": int(obj_id), "primitives": heads}, _primitive_arrays(primitives, "")


def camera_header(camera: Camera) -> dict:
    """A :class:`~pvnet_data.generation.renderer.Camera` as JSON."""
    return {"K": camera.K.tolist(), "width": camera.width, "height": camera.height, "R": camera.R.tolist(),
            "t": camera.t.tolist(), "near": camera.near, "far": camera.far}


def render_message(obj_id: int, camera: Camera, lamps: list[ObjectLamp], lighting: Lighting, seed: int,
                   own: list[Factors], material: Material | None = None) -> tuple[dict, dict]:
    """The ``render`` request: object ``obj_id`` (kept, of factors ``own``) in
    ``material`` (None: its own) seen by ``camera``, lit by ``lamps`` (its
    frame) and ``lighting``'s ambient and environment."""
    header = {"op": "render", "obj_id": int(obj_id), "camera": camera_header(camera), "seed": int(seed),
              "lights": [{"position": l.position.tolist(), "color": l.color.tolist(), "power": l.power_w}
                         for l in lamps],
              "ambient": np.asarray(lighting.ambient, np.float64).tolist()}
    if material is not None:
        header["primitives"] = [apply_material(material, f).params() for f in own]
    arrays = {}
    if lighting.environment is not None:
        header["environment_strength"] = float(lighting.environment_strength)
        arrays["environment"] = np.asarray(lighting.environment, np.uint8)
    return header, arrays


def _surfaces(scene: Scene, arrays: dict) -> list[dict]:
    surfaces = []
    for s, surface in enumerate(scene.surfaces):
        m, key = surface.mesh, f"s{s}_"
        arrays[key + "positions"] = np.asarray(m.vertices, np.float32)
        arrays[key + "indices"] = np.asarray(m.faces, np.int32)
        arrays[key + "normals"] = np.asarray(m.vertex_normals, np.float32)
        if surface.emissive:
            surfaces.append({"emissive": True, "glow": surface.glow.tolist()})
        else:
            arrays[key + "uv"] = np.asarray(m.visual.uv, np.float32)
            arrays[key + "texture"] = np.ascontiguousarray(surface.texture)
            for kind in ROOM_MAPS:  # a PBR set's maps, non-colour data (cycles_bpy.room_material)
                if getattr(surface, f"{kind}_map") is not None:
                    arrays[key + kind] = np.ascontiguousarray(getattr(surface, f"{kind}_map"))
            surfaces.append({"emissive": False, "material": surface.factors.params()})
    return surfaces


def scene_message(scene: Scene) -> tuple[dict, dict]:
    """The ``scene`` request: ``scene``'s objects (meshes as pyrender reads
    them, in their materials, with their poses), the room's surfaces, the
    lights (power in watts; a sun's in lux) and the ambient light."""
    objects, arrays = [], {}
    for j, obj in enumerate(scene.objects):
        primitives = _primitives(obj.mesh)
        heads = [apply_material(obj.material, Factors.of(p.material)).params() for p in primitives]
        objects.append({"primitives": heads, "T_world_from_obj": np.asarray(obj.T_world_from_obj).tolist()})
        arrays.update(_primitive_arrays(primitives, f"o{j}_"))
    lights = [{"kind": l.kind, "T_world_from_light": np.asarray(l.T_world_from_light).tolist(),
               "color": np.asarray(l.color, np.float64).tolist(), "power": l.power_w,
               "cone_rad": float(l.cone_rad)} for l in scene.lights]
    header = {"op": "scene", "key": repr(scene.key), "objects": objects, "surfaces": _surfaces(scene, arrays),
              "lights": lights, "ambient": np.asarray(scene.ambient, np.float64).tolist()}
    return header, arrays


def render_scene_message(camera: Camera, seed: int) -> tuple[dict, dict]:
    """The ``render_scene`` request: the scene last sent, seen by ``camera``."""
    return {"op": "render_scene", "camera": camera_header(camera), "seed": int(seed)}, {}


def _render_seed(base: int, *parts) -> int:
    h = hashlib.blake2b(digest_size=4)
    for part in parts:
        h.update(np.ascontiguousarray(part, np.float64).tobytes())
    return (int.from_bytes(h.digest(), "little") + int(base)) % (2**31)


def object_seed(settings: CyclesSpec, obj_id: int, camera: Camera) -> int:
    """A render's seed: ``cycles.seed`` plus a digest of the object, the image size, the pose and K."""
    return _render_seed(settings.seed, [obj_id, camera.width, camera.height], camera.R, camera.t, camera.K)


def _hash_key(key) -> float:
    """A scene key (a tuple of ints and strings) as a number for the seed digest."""
    return float(int.from_bytes(hashlib.blake2b(repr(key).encode(), digest_size=6).digest(), "little"))


def scene_seed(settings: CyclesSpec, scene: Scene, camera: Camera) -> int:
    """A scene view's seed: ``cycles.seed`` plus a digest of the scene's key, the image size, the pose and K."""
    return _render_seed(settings.seed, [_hash_key(scene.key), camera.width, camera.height], camera.R, camera.t,
                        camera.K)
