"""Physically placed scenes: the spec's objects (several instances of each),
distractor meshes and primitives dropped by rigid-body physics into a textured
room (or stood upright on its floor), lit by a ceiling light and spot lights
with shadows, each instance of its own material, and seen from many cameras;
the ``scenes`` part of ``pvnet-data render``, as BOP's training images have
been made since 2020 (BlenderProc), with pvnet-data's exact labels.

Scene ``s`` is set up from its own generator (:func:`pvnet_data.generation.
sampling.scene_rng`): which objects, where they come to rest
(:func:`pvnet_data.generation.physics.settle`), their materials, the room's
texture and the lights. A placement that does not come to rest, or whose pile
rises through the ceiling, is drawn again from :func:`placement_rng` (the
scene's seed and the attempt), counted in the params (``placement_attempts``);
what can be known to fail stops the command before anything is written
(:mod:`pvnet_data.generation.scenes_checks`). Sample ``i`` is view ``i % views`` of scene ``i //
views``, drawn from its own generator: a point of interest at a random
target's centre, a camera on a shell around it (distance, elevation, azimuth,
roll), inside the room and no nearer than ``cameras.min_distance_m`` to any
object. A view that breaks either, or in which no target shows, is drawn
again (``view_redraws`` in the sample's params, summed by ``inspect``); after
``cameras.max_redraws`` the sample is skipped, never stored with an empty label.

Labels: the renderer draws the scene with an exact instance-index image
(``Renderer.render_scene``); a target's visible mask is its pixels there, its
whole silhouette (``px_count_all``, ``bbox_obj``) a render of it alone, as in
every other part. Depth is the whole scene's (room and distractors too), as
BOP's; the camera's pose in the scene frame is in the params (``cam_R_w2c``,
``cam_t_w2c``, metres), which the BOP export writes to ``scene_camera.json``.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass

import numpy as np

from pvnet_data.assets.backgrounds import Backgrounds
from pvnet_data.assets.models import ObjectModel, load_distractors, mesh_files, spec_models
from pvnet_data.errors import SpecError
from pvnet_data.generation.annotations import add_keypoint_flags, instance_annotation, model_keypoints
from pvnet_data.generation.jobs import PartPlan
from pvnet_data.generation.physics import PHYSICS_VERSION, PlacementFailed, Room, collision_shape, settle
from pvnet_data.generation.sampling import SCENE_KEY, sample_directions, sample_rng, scene_rng
from pvnet_data.generation.scenes_checks import CAMERA_MARGIN_M, check_scenes
from pvnet_data.generation.materials import draw_material
from pvnet_data.generation.scene import Scene, SceneObject, primitive_mesh, room_surfaces, scene_lights
from pvnet_data.generation.tiles import render_object, spec_renderer
from pvnet_data.geometry import look_at_R_cam_from_obj, make_T, rotation_about_axis
from pvnet_data.placed import Placed
from pvnet_data.store.files import listing_digest
from pvnet_data.store.sample import Sample

log = logging.getLogger(__name__)

__all__ = ["SceneContext", "scene_context", "scenes_plan", "scenes_assets", "scene_textures",
           "SCENE_DISTRACTOR_ID_BASE"]

#: Ids of the scenes' distractor meshes, clear of any object id and of composites' distractors.
SCENE_DISTRACTOR_ID_BASE = 2_000_000
#: Side of the room's texture image, in pixels.
TEXTURE_PX = 512
#: Cameras keep this far inside the walls, the floor and the ceiling.
WALL_MARGIN_M = CAMERA_MARGIN_M
#: Placements of a scene's objects drawn (the first from the scene's generator,
#: then from :func:`placement_rng`) before a scene that never comes to rest, or
#: whose pile rises through the ceiling, stops the command.
PLACEMENT_ATTEMPTS = 8
CEILING = "the pile rises through the ceiling"


def placement_rng(seed: int, scene: int, attempt: int) -> np.random.Generator:
    """The generator of placement ``attempt`` (>= 1) of scene ``scene``: from the
    root seed, the scene and the attempt alone, so that a redrawn scene is the
    same in every worker and apart from every other scene's draws."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(SCENE_KEY, scene, attempt)))


def scene_textures(spec) -> Backgrounds:
    """The images the room's surfaces are textured with: ``scenes.room.textures_dir``,
    else the spec's background photos, else procedural ones."""
    room = spec.scenes.room
    if room.textures_dir is not None:
        return Backgrounds(spec.resolve(room.textures_dir), spec.source, "scenes.room.textures_dir")
    folder = spec.resolve(spec.backgrounds.dir) if spec.backgrounds.dir is not None else None
    return Backgrounds(folder, spec.source)


def scenes_assets(spec) -> dict:
    """What the scenes of a spec depend on beyond the spec (for its hash): the
    version of the simulation and of the placement (scenes made by another one
    are other scenes: never mixed in a resume), the texture folder and the
    distractor meshes; empty without scenes, so that the hash of a spec
    without scenes is what it always was."""
    sc = spec.scenes
    if sc is None:
        return {}
    assets = {"scene_physics": str(PHYSICS_VERSION)}
    if sc.room.textures_dir is not None:
        assets["scene_textures"] = scene_textures(spec).digest()
    if sc.distractors.dir is not None:
        folder = spec.resolve(sc.distractors.dir)
        assets["scene_distractors"] = listing_digest(hashlib.sha256(), folder, mesh_files(folder)).hexdigest()
    return assets


@dataclass
class SetUp:
    """One scene as a worker keeps it while it draws its views."""

    index: int
    scene: Scene
    targets: list  # (j, model): scene.objects[j] is an instance of model
    hulls: list  # per scene object, its hull's vertices in the world frame
    params: dict


class SceneContext:
    """What a worker holds to make scene samples."""

    def __init__(self, spec, renderer_factory):
        self.spec, self.sc = spec, spec.scenes
        self.models = spec_models(spec)
        self.keypoints = model_keypoints(self.models)
        self.renderer = spec_renderer(renderer_factory, spec)
        for m in self.models:
            self.renderer.add_object(m.info.obj_id, m.mesh)
        self.distractors: list[ObjectModel] = [] if self.sc.distractors.dir is None else load_distractors(
            spec.resolve(self.sc.distractors.dir), self.sc.distractors.units, SCENE_DISTRACTOR_ID_BASE)
        self.textures = scene_textures(spec)
        self._shapes: dict[int, object] = {}
        self._setup: SetUp | None = None

    def _shape(self, mesh, name: str, kept: bool):
        """The collision shape of ``mesh``; those of the meshes the context
        keeps (``kept``: objects and distractor meshes) are made once."""
        if not kept:  # a primitive, made for this scene
            return collision_shape(mesh, name)
        shape = self._shapes.get(id(mesh))
        if shape is None:
            shape = self._shapes[id(mesh)] = collision_shape(mesh, name)
        return shape

    def setup(self, s: int) -> SetUp:
        """Scene ``s`` (module docstring), kept for its next views."""
        if self._setup is not None and self._setup.index == s:
            return self._setup
        sc, spec = self.sc, self.spec
        rng = scene_rng(spec.seed, s)
        chosen = []  # (mesh, obj_id or None, name, model or None, kept by the context)
        for m in self.models:
            for _ in range(int(rng.integers(sc.instances[0], sc.instances[1] + 1))):
                chosen.append((m.mesh, m.info.obj_id, m.info.name, m, True))
        if self.distractors:
            for _ in range(int(rng.integers(sc.distractors.count[0], sc.distractors.count[1] + 1))):
                d = self.distractors[int(rng.integers(len(self.distractors)))]
                chosen.append((d.mesh, None, d.info.name, None, True))
        for _ in range(int(rng.integers(sc.distractors.primitives[0], sc.distractors.primitives[1] + 1))):
            mesh, kind = primitive_mesh(rng, sc.distractors.primitive_size_m)
            chosen.append((mesh, None, kind, None, False))
        shapes = [self._shape(mesh, name, kept) for mesh, _, name, _, kept in chosen]
        settled, hulls, attempts = self._place(s, rng, chosen, shapes)
        objects, targets = [], []
        for (mesh, obj_id, name, model, _), T in zip(chosen, settled.T_world_from_obj):
            if model is not None:
                targets.append((len(objects), model))
            objects.append(SceneObject(mesh, T, draw_material(rng, sc.materials), obj_id, name))
        texture, texture_name = self.textures.sample(rng, TEXTURE_PX, TEXTURE_PX)
        centres = np.array([objects[j].T_world_from_obj[:3, :3] @ m.info.center_3d + objects[j].T_world_from_obj[:3, 3]
                            for j, m in targets])
        lights, ambient = scene_lights(rng, sc.lights, centres.mean(axis=0))
        surfaces = room_surfaces(sc.room.size_m, sc.room.height_m, sc.room.texture_tile_m,
                                 np.ascontiguousarray(texture), lights[0].color)
        scene = Scene((spec.seed, s), tuple(objects), surfaces, lights, ambient, sc.lights.shadows,
                      float(np.hypot(sc.room.size_m * np.sqrt(2), sc.room.height_m)))
        params = {"scene": s, "texture": texture_name, "physics_steps": settled.steps, "at_rest": settled.at_rest,
                  "placement_attempts": attempts,
                  "ambient": float(ambient[0]), "lights": [light.params() for light in lights],
                  "objects": [{"name": o.name, "obj_id": o.obj_id, "T_world_from_obj": o.T_world_from_obj.tolist(),
                               "color_scale": list(o.material.color_scale), "roughness": o.material.roughness,
                               "metallic": o.material.metallic} for o in objects]}
        self._setup = SetUp(s, scene, targets, hulls, params)
        return self._setup

    def _place(self, s: int, rng, chosen: list, shapes: list):
        """Where scene ``s``'s objects come to rest: ``(settled, hulls, attempts)``,
        ``hulls`` each object's hull vertices in the world frame. The first
        placement is drawn from the scene's generator; one still moving after
        the simulation's time, one whose pile rises through the ceiling, or an
        upright one with no free place is drawn again from
        :func:`placement_rng` (``placement_attempts`` in the params, summed by
        ``inspect``), and after :data:`PLACEMENT_ATTEMPTS` the command stops."""
        sc, spec = self.sc, self.spec
        room = Room(sc.room.size_m, sc.spawn_side_m)
        why: dict[str, int] = {}
        for attempt in range(PLACEMENT_ATTEMPTS):
            draw = rng if attempt == 0 else placement_rng(spec.seed, s, attempt)
            try:
                settled = settle(shapes, room, draw, sc.placement, min_gap_m=sc.min_gap_m)
            except PlacementFailed:  # upright: no free place this time
                why["no free place upright"] = why.get("no free place upright", 0) + 1
                continue
            except SpecError as exc:  # the objects themselves cannot fit: no placement helps
                field = {"room.size_m": "scenes.room.size_m", "room.spawn_size_m": "scenes.spawn_size_m"}.get(
                    exc.field, f"scenes.{exc.field}" if exc.field else "scenes")
                raise SpecError(spec.source, field, f"{exc.message} (scene {s}: {len(chosen)} objects; fewer "
                                                    "scenes.instances or distractors, or a larger room)") from None
            hulls = []
            for (mesh, _, _, model, _), T in zip(chosen, settled.T_world_from_obj):
                hull = model.hull_vertices if model is not None else np.asarray(mesh.convex_hull.vertices)
                hulls.append(hull @ T[:3, :3].T + T[:3, 3])
            top = max(float(h[:, 2].max()) for h in hulls)
            reason = (f"still moving after {settled.steps} physics steps" if not settled.at_rest else
                      CEILING if top > sc.room.height_m else None)
            if reason is not None:
                why[reason] = why.get(reason, 0) + 1
            else:
                if attempt:
                    log.info("scenes: scene %d placed at attempt %d (%s)", s, attempt + 1,
                             ", ".join(f"{k}: {n}" for k, n in why.items()))
                return settled, hulls, attempt + 1
        reasons = ", ".join(f"{k}: {n}" for k, n in why.items())
        field = "scenes.room.height_m" if CEILING in why else (
            "scenes.spawn_size_m" if sc.placement == "upright" else "scenes.placement")
        advice = ("a larger scenes.spawn_size_m" if sc.placement == "upright" else
                  "a larger or taller room, or placement: upright")
        raise SpecError(spec.source, field, f"scene {s}: none of {PLACEMENT_ATTEMPTS} placements of its "
                                            f"{len(chosen)} objects could be used ({reasons}); fewer "
                                            f"scenes.instances or distractors, or {advice}")

    def _draw_view(self, rng, setup: SetUp):
        """A camera (module docstring): ``(R_cam_from_world, t, params)``, or
        ``(None, why)`` when it leaves the room or comes too near an object."""
        cams, room = self.sc.cameras, self.sc.room
        j, model = setup.targets[int(rng.integers(len(setup.targets)))]
        T = setup.scene.objects[j].T_world_from_obj
        poi = T[:3, :3] @ model.info.center_3d + T[:3, 3]
        d, el, az = sample_directions(rng, 1, cams.elevation_deg, cams.azimuth_deg)
        distance = float(rng.uniform(*cams.distance_m))
        inplane = float(rng.uniform(*cams.inplane_deg))
        centre = poi + distance * d[0]
        half = room.size_m / 2 - WALL_MARGIN_M
        if np.any(np.abs(centre[:2]) > half) or not WALL_MARGIN_M < centre[2] < room.height_m - WALL_MARGIN_M:
            return None, "outside the room"
        nearest = min(float(np.min(np.linalg.norm(h - centre, axis=1))) for h in setup.hulls)
        if nearest < cams.min_distance_m:
            return None, "too near an object"
        R = rotation_about_axis([0.0, 0.0, 1.0], np.radians(inplane)) @ look_at_R_cam_from_obj(d[0])
        t = -R @ centre
        return (R, t, {"poi": poi.tolist(), "distance_m": distance, "elevation_deg": float(el[0]),
                       "azimuth_deg": float(az[0]), "inplane_deg": inplane, "target": j}), None

    def make_sample(self, index: int) -> Sample | None:
        spec, sc = self.spec, self.sc
        W, H = spec.camera.width, spec.camera.height
        K = np.asarray(spec.camera.K, np.float64)
        s, v = divmod(index, sc.views)
        setup = self.setup(s)
        rng = sample_rng(spec.seed, "scenes", index)
        why: dict[str, int] = {}
        for redraws in range(sc.cameras.max_redraws + 1):
            view, reason = self._draw_view(rng, setup)
            if view is None:
                why[reason] = why.get(reason, 0) + 1
                continue
            R, t, view_params = view
            out = self.renderer.render_scene(setup.scene, R, t, K, W, H)
            mask, instances, objects = self._annotate(out.ids, R, t, K, setup)
            if instances:
                params = {**setup.params, "view": v, "cam_R_w2c": R.tolist(), "cam_t_w2c": t.tolist(), **view_params,
                          "view_redraws": redraws, "redrawn_because": why, "instance_objects": objects}
                sample = Sample(index, "scene", out.rgb, K, Placed.tight(mask), Placed.tight(out.depth), instances,
                                params)
                return add_keypoint_flags(sample, self.keypoints)
            why["no target visible"] = why.get("no target visible", 0) + 1
        log.warning("scenes/%06d: no view in %d draws (%s); the sample is skipped", index, sc.cameras.max_redraws + 1,
                    ", ".join(f"{k}: {n}" for k, n in why.items()))
        return None

    def _annotate(self, ids, R, t, K, setup: SetUp):
        """The instance mask and annotations of the targets that show, and
        which of the scene's objects each instance is (its index in ``objects``)."""
        W, H = self.spec.camera.width, self.spec.camera.height
        T_cam_from_world = make_T(R, t)
        mask = np.zeros((H, W), np.uint16)
        instances, objects = [], []
        for j, model in setup.targets:
            visible = ids == j + 1
            shown = int(np.count_nonzero(visible))
            if shown == 0:
                continue
            T = T_cam_from_world @ setup.scene.objects[j].T_world_from_obj
            whole = render_object(self.renderer, model, T[:3, :3], T[:3, 3], K, W, H, None)
            px_all = max(whole.px_count_all, shown)
            if shown < self.sc.min_visib_fract * px_all:
                continue
            mask[visible] = len(instances) + 1
            instances.append(instance_annotation(model.info.obj_id, T[:3, :3], T[:3, 3], K, model.info.keypoints_3d,
                                                 visible, px_all, whole.bbox_obj))
            objects.append(j)
        return mask, instances, objects


def scene_context(spec, renderer_factory) -> SceneContext:
    """Worker-side context for the ``scenes`` part."""
    return SceneContext(spec, renderer_factory)


def scenes_plan(spec) -> PartPlan | None:
    """The ``scenes`` part of a spec: ``scenes.count`` scenes of ``scenes.views``
    views each; None for none. Views without a visible target are skipped."""
    sc = spec.scenes
    if sc is None or sc.count <= 0:
        return None
    check_scenes(spec)  # what can be known to fail, before anything is written
    meta = {"scenes": sc.count, "views": sc.views, "placement": sc.placement, "exact_masks": False}
    return PartPlan("scenes", "scene", sc.count * sc.views, spec.output.shard_size, scene_context, meta,
                    exact_counts=False, max_skipped=0.5,
                    skip_hint="a view is skipped when no camera in scenes.cameras.max_redraws + 1 draws stays "
                              "inside the room, clear of every object, and sees a target: check scenes.cameras "
                              "(distance_m, elevation_deg, min_distance_m) against scenes.room and the objects' "
                              "sizes")
