"""A physically placed scene's set-up as steps, each a function of the spec's
``scenes`` section, the meshes a worker holds and a random generator, in the
order they draw from the scene's generator (:func:`pvnet_data.generation.
sampling.scene_rng`), so that a scene is a function of its seed:

1. :func:`choose_objects`: which objects, :class:`ChosenObject` records (the
   spec's objects, several instances of each; distractor meshes; primitives);
2. :func:`place_objects`: where they come to rest, a :class:`Placement`
   (physics behind :func:`pvnet_data.generation.physics.settle`; a placement
   that cannot be used drawn again from :func:`placement_rng`);
3. :func:`dress_scene`: each object's material, the room's texture and the
   lights: the :class:`~pvnet_data.generation.scene.Scene` a renderer draws,
   and :func:`scene_params`, what a sample's params say of it;
4. for each view, :func:`draw_camera`: a :class:`CameraDraw` (its own
   generator, :func:`pvnet_data.generation.sampling.sample_rng`).

Errors a spec can cause are :class:`~pvnet_data.errors.SpecError` naming the
spec file and its field: the room the physics gets names its own settings
(:func:`spec_room`), so nothing is renamed on the way.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import trimesh

from pvnet_data.assets.models import ObjectModel
from pvnet_data.assets.texture_sets import RoomTexture, draw_room_texture
from pvnet_data.errors import SpecError
from pvnet_data.generation.materials import draw_material
from pvnet_data.generation.physics import CollisionShape, PlacementFailed, Room, settle
from pvnet_data.generation.sampling import SCENE_KEY, pose_from_view, sample_directions
from pvnet_data.generation.scene import Scene, SceneObject, primitive_mesh, room_surfaces, scene_lights
from pvnet_data.generation.scenes_checks import CAMERA_MARGIN_M

log = logging.getLogger(__name__)

__all__ = ["ChosenObject", "Placement", "CameraDraw", "choose_objects", "spec_room", "place_objects",
           "placement_rng", "target_centres", "dress_scene", "scene_params", "draw_camera", "PLACEMENT_ATTEMPTS",
           "TEXTURE_PX", "WALL_MARGIN_M", "CEILING"]

#: Side of the room's texture image, in pixels.
TEXTURE_PX = 512
#: Cameras keep this far inside the walls, the floor and the ceiling.
WALL_MARGIN_M = CAMERA_MARGIN_M
#: Placements of a scene's objects drawn (the first from the scene's generator,
#: then from :func:`placement_rng`) before a scene that never comes to rest, or
#: whose pile rises through the ceiling, stops the command.
PLACEMENT_ATTEMPTS = 8
CEILING = "the pile rises through the ceiling"


@dataclass(frozen=True, eq=False)
class ChosenObject:
    """One object of a scene, before it is placed: its ``mesh`` (metres, its
    own frame) and ``name``; ``model``, the spec's object it is an instance of
    (a target), or None (a distractor mesh or a primitive); ``kept``: the
    worker holds the mesh for every scene (objects, distractor meshes), so its
    collision shape is made once; a primitive's is made for its scene;
    ``origin``, a distractor mesh's (:attr:`~pvnet_data.assets.models.ObjectModel.origin`)
    or a primitive's draw (:func:`~pvnet_data.generation.scene.primitive_mesh`),
    recorded in the params."""

    mesh: trimesh.Trimesh
    name: str
    model: ObjectModel | None = None
    kept: bool = True
    origin: dict | None = None

    @property
    def obj_id(self) -> int | None:
        """A target's object id; None for a distractor."""
        return None if self.model is None else self.model.info.obj_id


@dataclass(frozen=True, eq=False)
class Placement:
    """Where a scene's objects came to rest, in the order they were chosen:
    ``T_world_from_obj`` (N, 4, 4) metres, world z up, the floor at z = 0;
    ``hulls_world`` each object's convex hull vertices (V_j, 3) in the world
    frame (the cameras keep clear of them); ``steps`` simulated and
    ``at_rest`` (:class:`~pvnet_data.generation.physics.SettledScene`);
    ``attempts``, the placements drawn (1: the first was used)."""

    T_world_from_obj: np.ndarray
    hulls_world: tuple[np.ndarray, ...]
    steps: int
    at_rest: bool
    attempts: int


@dataclass(frozen=True, eq=False)
class CameraDraw:
    """A view's camera as drawn: ``R_cam_from_world`` (3, 3) and
    ``t_cam_from_world`` (3,) metres, OpenCV axes; looking at ``poi`` (3,),
    the centre of the scene's object ``target`` (its index in the scene's
    objects), from ``distance_m`` at ``elevation_deg`` and ``azimuth_deg``,
    rolled by ``inplane_deg`` about its optical axis."""

    R_cam_from_world: np.ndarray
    t_cam_from_world: np.ndarray
    poi: np.ndarray
    distance_m: float
    elevation_deg: float
    azimuth_deg: float
    inplane_deg: float
    target: int

    def params(self) -> dict:
        """How it was drawn, in a sample's params (its pose is the sample's scene camera)."""
        return {"poi": self.poi.tolist(), "distance_m": self.distance_m, "elevation_deg": self.elevation_deg,
                "azimuth_deg": self.azimuth_deg, "inplane_deg": self.inplane_deg, "target": self.target}


def _count(rng: np.random.Generator, lo_hi) -> int:
    """A count drawn uniformly from the inclusive range ``lo_hi``."""
    return int(rng.integers(lo_hi[0], lo_hi[1] + 1))


def choose_objects(rng: np.random.Generator, sc, models: list[ObjectModel],
                   distractors: list[ObjectModel]) -> tuple[ChosenObject, ...]:
    """A scene's objects from ``sc`` (:class:`pvnet_data.spec.scenes.ScenesSpec`):
    ``scenes.instances`` of each of ``models``, ``scenes.distractors.count``
    of ``distractors`` (meshes, drawn with replacement) and
    ``scenes.distractors.primitives`` primitives, in that order."""
    chosen = [ChosenObject(m.mesh, m.info.name, m) for m in models for _ in range(_count(rng, sc.instances))]
    if distractors:
        for _ in range(_count(rng, sc.distractors.count)):
            d = distractors[int(rng.integers(len(distractors)))]
            chosen.append(ChosenObject(d.mesh, d.info.name, origin=d.origin))
    for _ in range(_count(rng, sc.distractors.primitives)):
        mesh, kind, draw = primitive_mesh(rng, sc.distractors.primitive_size_m)
        chosen.append(ChosenObject(mesh, kind, kept=False, origin=draw))
    return tuple(chosen)


def spec_room(sc) -> Room:
    """The room the physics places ``sc``'s objects in, naming the spec's
    settings its sizes came from (so do the errors about them)."""
    return Room(sc.room.size_m, sc.spawn_side_m, size_field="scenes.room.size_m", spawn_field="scenes.spawn_size_m")


def placement_rng(seed: int, scene: int, attempt: int) -> np.random.Generator:
    """The generator of placement ``attempt`` (>= 1) of scene ``scene``: from the
    root seed, the scene and the attempt alone, so that a redrawn scene is the
    same in every worker and apart from every other scene's draws."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(SCENE_KEY, scene, attempt)))


def _hull_obj(chosen: ChosenObject, shape: CollisionShape) -> np.ndarray:
    """(V, 3) the object's convex hull vertices in its own frame: a target's
    the model's (of the vertices its faces use), a distractor's its collision
    shape's (made once, not again each scene)."""
    return chosen.model.hull_vertices if chosen.model is not None else np.asarray(shape.hull.vertices)


def place_objects(chosen: tuple[ChosenObject, ...], shapes: list[CollisionShape], rng: np.random.Generator, sc,
                  source, seed: int, scene: int) -> Placement:
    """Where scene ``scene``'s ``chosen`` objects (colliding as ``shapes``)
    come to rest. The first placement is drawn from ``rng``, the scene's
    generator; one still moving after the simulation's time, one whose pile
    rises through the ceiling, or an upright one with no free place is drawn
    again from :func:`placement_rng`, and after :data:`PLACEMENT_ATTEMPTS` a
    SpecError naming ``source`` (the spec file) stops the command; so do
    objects that cannot fit at all, which no placement helps."""
    why: dict[str, int] = {}
    for attempt in range(PLACEMENT_ATTEMPTS):
        draw = rng if attempt == 0 else placement_rng(seed, scene, attempt)
        try:
            settled = settle(shapes, spec_room(sc), draw, sc.placement, min_gap_m=sc.min_gap_m)
        except PlacementFailed:  # upright: no free place this time
            why["no free place upright"] = why.get("no free place upright", 0) + 1
            continue
        except SpecError as exc:  # the objects themselves cannot fit: its field is the spec's (spec_room)
            raise SpecError(source, exc.field, f"{exc.message} (scene {scene}: {len(chosen)} objects; fewer "
                                               "scenes.instances or distractors, or a larger room)") from None
        hulls = tuple(_hull_obj(c, shape) @ T[:3, :3].T + T[:3, 3]
                      for c, shape, T in zip(chosen, shapes, settled.T_world_from_obj))
        top = max(float(h[:, 2].max()) for h in hulls)
        reason = (f"still moving after {settled.steps} physics steps" if not settled.at_rest else
                  CEILING if top > sc.room.height_m else None)
        if reason is None:
            if attempt:
                log.info("scenes: scene %d placed at attempt %d (%s)", scene, attempt + 1,
                         ", ".join(f"{k}: {n}" for k, n in why.items()))
            return Placement(settled.T_world_from_obj, hulls, settled.steps, settled.at_rest, attempt + 1)
        why[reason] = why.get(reason, 0) + 1
    reasons = ", ".join(f"{k}: {n}" for k, n in why.items())
    field = "scenes.room.height_m" if CEILING in why else (
        "scenes.spawn_size_m" if sc.placement == "upright" else "scenes.placement")
    advice = ("a larger scenes.spawn_size_m" if sc.placement == "upright" else
              "a larger or taller room, or placement: upright")
    raise SpecError(source, field, f"scene {scene}: none of {PLACEMENT_ATTEMPTS} placements of its {len(chosen)} "
                                   f"objects could be used ({reasons}); fewer scenes.instances or distractors, "
                                   f"or {advice}")


def target_centres(chosen: tuple[ChosenObject, ...],
                   T_world_from_obj: np.ndarray) -> tuple[tuple[int, ...], np.ndarray]:
    """The targets (the spec's objects' instances) among ``chosen``: their
    indices, and their models' centres (T, 3) in the world."""
    targets = tuple(j for j, c in enumerate(chosen) if c.model is not None)
    centres = np.array([T_world_from_obj[j][:3, :3] @ chosen[j].model.info.center_3d + T_world_from_obj[j][:3, 3]
                        for j in targets])
    return targets, centres


def dress_scene(rng: np.random.Generator, sc, key: tuple, chosen: tuple[ChosenObject, ...], placement: Placement,
                centres: np.ndarray, textures) -> tuple[Scene, RoomTexture]:
    """The scene a renderer draws, and the room's texture as drawn: each
    object placed in a material of its own (``scenes.materials``), the room
    textured from ``textures`` (images, :class:`~pvnet_data.assets.backgrounds.Backgrounds`,
    or PBR material sets, :class:`~pvnet_data.assets.texture_sets.TextureSets`),
    lit about the targets' mean centre (``centres``, :func:`target_centres`;
    ``scenes.lights``); ``key`` names it for the renderer (seed, scene)."""
    objects = tuple(SceneObject(c.mesh, T, draw_material(rng, sc.materials), c.obj_id, c.name)
                    for c, T in zip(chosen, placement.T_world_from_obj))
    room = draw_room_texture(textures, rng, TEXTURE_PX)
    lights, ambient = scene_lights(rng, sc.lights, centres.mean(axis=0))
    maps = {f"{kind}_map": getattr(room, kind) for kind in ("roughness", "normal", "metallic")
            if getattr(room, kind) is not None}
    surfaces = room_surfaces(sc.room.size_m, sc.room.height_m, sc.room.texture_tile_m, room.color,
                             lights[0].color, maps)
    extent = float(np.hypot(sc.room.size_m * np.sqrt(2), sc.room.height_m))
    return Scene(key, objects, surfaces, lights, ambient, sc.lights.shadows, extent), room


def scene_params(scene_index: int, scene: Scene, room: RoomTexture, placement: Placement,
                 chosen: tuple[ChosenObject, ...] = ()) -> dict:
    """What every view's params say of its scene: its index, the room's
    texture (``texture``, its name; ``room_texture``, where it came from and
    how it was drawn: :meth:`~pvnet_data.assets.texture_sets.RoomTexture.params`),
    physics and placements, the lights as drawn (:meth:`~pvnet_data.generation.
    scene.SceneLight.params`), the ambient light, and each object's name, id,
    pose and material (its draw), and for a distractor mesh with an origin
    (``chosen``, in the scene's order) that origin as ``distractor`` (a BOP
    models folder and object id), for a primitive its draw (kind, sizes, colour)."""
    origins = [c.origin for c in chosen] + [None] * (len(scene.objects) - len(chosen))
    return {"scene": scene_index, "texture": room.name, "room_texture": room.params(),
            "physics_steps": placement.steps, "at_rest": placement.at_rest, "placement_attempts": placement.attempts,
            "ambient": float(scene.ambient[0]), "lights": [light.params() for light in scene.lights],
            "objects": [{"name": o.name, "obj_id": o.obj_id, "T_world_from_obj": o.T_world_from_obj.tolist(),
                         **o.material.params(), **({"distractor": origin} if origin else {})}
                        for o, origin in zip(scene.objects, origins)]}


def draw_camera(rng: np.random.Generator, sc, targets: tuple[int, ...], centres: np.ndarray,
                hulls_world: tuple[np.ndarray, ...]) -> tuple[CameraDraw | None, str | None]:
    """A camera for one view: a point of interest at a random target's centre
    (``targets``, ``centres``: :func:`target_centres`), a camera on a shell around it (``scenes.cameras``: distance,
    elevation, azimuth, roll). ``(camera, None)``, or ``(None, why)`` for one
    outside the room (:data:`WALL_MARGIN_M` inside its walls, floor and
    ceiling) or nearer than ``cameras.min_distance_m`` to an object's hull."""
    cams, room = sc.cameras, sc.room
    k = int(rng.integers(len(targets)))
    poi = centres[k]
    d, el, az = sample_directions(rng, 1, cams.elevation_deg, cams.azimuth_deg)
    distance = float(rng.uniform(*cams.distance_m))
    inplane = float(rng.uniform(*cams.inplane_deg))
    centre = poi + distance * d[0]
    half = room.size_m / 2 - WALL_MARGIN_M
    if np.any(np.abs(centre[:2]) > half) or not WALL_MARGIN_M < centre[2] < room.height_m - WALL_MARGIN_M:
        return None, "outside the room"
    if min(float(np.min(np.linalg.norm(h - centre, axis=1))) for h in hulls_world) < cams.min_distance_m:
        return None, "too near an object"
    R, _ = pose_from_view(d[0], inplane, distance, poi, None)  # no centre_px: K unused
    # t from the camera's centre, as scenes always were: pose_from_view's own,
    # (0, 0, d) - R @ poi, is the same number but not the same bits.
    t = -R @ centre
    return CameraDraw(R, t, poi, distance, float(el[0]), float(az[0]), inplane, targets[k]), None
