"""Physically placed scenes: the spec's objects (several instances of each),
distractor meshes and primitives dropped by rigid-body physics into a textured
room (or stood upright on its floor), lit by a ceiling light and spot lights
with shadows, each instance of its own material, and seen from many cameras;
the ``scenes`` part of ``pvnet-data render``, as BOP's training images have
been made since 2020 (BlenderProc), with pvnet-data's exact labels.

Scene ``s`` is set up from its own generator (:func:`pvnet_data.generation.
sampling.scene_rng`) by the steps of :mod:`pvnet_data.generation.scene_setup`:
which objects, where they come to rest
(:func:`pvnet_data.generation.physics.settle`), their materials, the room's
texture and the lights. A placement that does not come to rest, or whose pile
rises through the ceiling, is drawn again from
:func:`~pvnet_data.generation.scene_setup.placement_rng` (the scene's seed and
the attempt), counted in the params (``placement_attempts``); what can be
known to fail stops the command before anything is written
(:mod:`pvnet_data.generation.scenes_checks`). Sample ``i`` is view ``i % views``
of scene ``i // views``, drawn from its own generator: a point of interest at
a random target's centre, a camera on a shell around it (distance, elevation,
azimuth, roll), inside the room and no nearer than ``cameras.min_distance_m``
to any object. A view that breaks either, or in which no target shows, is
drawn again (the sample's :class:`~pvnet_data.store.sample.SceneCamera` counts
them, ``view_redraws``, summed by ``inspect``); after ``cameras.max_redraws``
the sample is skipped, never stored with an empty label.

Labels: the renderer draws the scene with an exact instance-index image
(``Renderer.render_scene``); a target's visible mask is its pixels there, its
whole silhouette (``px_count_all``, ``bbox_obj``) a render of it alone, as in
every other part. Depth is the whole scene's (room and distractors too), as
BOP's; the camera's pose in the scene frame is the sample's ``scene_camera``
(:class:`~pvnet_data.store.sample.SceneCamera`, metres; in the shard's params
as ``cam_R_w2c``, ``cam_t_w2c``), which the BOP export writes to
``scene_camera.json``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from pvnet_data.assets.backgrounds import Backgrounds
from pvnet_data.assets.models import ObjectModel, distractors_digest, spec_distractors, spec_models
from pvnet_data.assets.texture_sets import TextureSets, room_textures
from pvnet_data.generation.annotations import add_keypoint_flags, instance_annotation, model_keypoints
from pvnet_data.generation.jobs import PartPlan
from pvnet_data.generation.physics import PHYSICS_VERSION, CollisionShape, collision_shape
from pvnet_data.generation.sampling import sample_rng, scene_rng
from pvnet_data.generation.scene_setup import (ChosenObject, Placement, choose_objects, draw_camera, dress_scene,
                                               place_objects, scene_params, target_centres)
from pvnet_data.generation.scenes_checks import check_scenes
from pvnet_data.generation.scene import Scene
from pvnet_data.generation.tiles import spec_renderer, whole_silhouettes
from pvnet_data.geometry import make_T
from pvnet_data.placed import Placed
from pvnet_data.store.sample import Sample, SceneCamera

log = logging.getLogger(__name__)

__all__ = ["SceneContext", "scene_context", "scenes_plan", "scenes_assets", "scene_textures",
           "SCENE_DISTRACTOR_ID_BASE"]

#: Ids of the scenes' distractor meshes, clear of any object id and of composites' distractors.
SCENE_DISTRACTOR_ID_BASE = 2_000_000


def scene_textures(spec) -> Backgrounds | TextureSets:
    """What the room's surfaces are textured with: ``scenes.room.textures_dir``
    (a folder of images, or of PBR material sets: :func:`~pvnet_data.assets.
    texture_sets.room_textures`), else the spec's background photos, else
    procedural ones."""
    room = spec.scenes.room
    if room.textures_dir is not None:
        return room_textures(spec.resolve(room.textures_dir), spec.source, "scenes.room.textures_dir")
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
    distractors = distractors_digest(spec, sc.distractors)  # a folder's meshes, or a BOP models folder's
    if distractors is not None:
        assets["scene_distractors"] = distractors
    return assets


@dataclass(frozen=True, eq=False)
class SetUp:
    """One scene as a worker keeps it while it draws its views: ``scene``, what
    the renderer draws (``scene.objects[j]`` is ``chosen[j]``, placed by
    ``placement``); ``targets``, the indices of the spec's objects' instances
    among them, and ``centres`` (T, 3) theirs in the world; ``params``, what
    every view's params say of the scene (:mod:`pvnet_data.generation.scene_setup`)."""

    index: int
    scene: Scene
    chosen: tuple[ChosenObject, ...]
    placement: Placement
    targets: tuple[int, ...]
    centres: np.ndarray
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
        self.distractors: list[ObjectModel] = spec_distractors(spec, self.sc.distractors, SCENE_DISTRACTOR_ID_BASE)
        self.textures = scene_textures(spec)
        self._shapes: dict[int, CollisionShape] = {}
        self._setup: SetUp | None = None

    def _shape(self, chosen: ChosenObject) -> CollisionShape:
        """The collision shape of a chosen object; those of the meshes the
        context keeps (objects and distractor meshes) are made once."""
        if not chosen.kept:  # a primitive, made for this scene
            return collision_shape(chosen.mesh, chosen.name)
        shape = self._shapes.get(id(chosen.mesh))
        if shape is None:
            shape = self._shapes[id(chosen.mesh)] = collision_shape(chosen.mesh, chosen.name)
        return shape

    def setup(self, s: int) -> SetUp:
        """Scene ``s`` (module docstring), kept for its next views: the steps
        of :mod:`pvnet_data.generation.scene_setup`, from the scene's generator."""
        if self._setup is not None and self._setup.index == s:
            return self._setup
        sc, spec = self.sc, self.spec
        rng = scene_rng(spec.seed, s)
        chosen = choose_objects(rng, sc, self.models, self.distractors)
        placement = place_objects(chosen, [self._shape(c) for c in chosen], rng, sc, spec.source, spec.seed, s)
        targets, centres = target_centres(chosen, placement.T_world_from_obj)
        scene, room_texture = dress_scene(rng, sc, (spec.seed, s), chosen, placement, centres, self.textures)
        self._setup = SetUp(s, scene, chosen, placement, targets, centres,
                            scene_params(s, scene, room_texture, placement, chosen))
        return self._setup

    def make_sample(self, index: int) -> Sample | None:
        spec, sc = self.spec, self.sc
        W, H = spec.camera.width, spec.camera.height
        K = np.asarray(spec.camera.K, np.float64)
        s, v = divmod(index, sc.views)
        setup = self.setup(s)
        rng = sample_rng(spec.seed, "scenes", index)
        why: dict[str, int] = {}
        for redraws in range(sc.cameras.max_redraws + 1):
            camera, reason = draw_camera(rng, sc, setup.targets, setup.centres, setup.placement.hulls_world)
            if camera is None:
                why[reason] = why.get(reason, 0) + 1
                continue
            R, t = camera.R_cam_from_world, camera.t_cam_from_world
            out = self.renderer.render_scene(setup.scene, R, t, K, W, H)
            mask, instances, objects = self._annotate(out.ids, R, t, K, setup)
            if instances:
                params = {**setup.params, "view": v, **camera.params(), "redrawn_because": why,
                          "instance_objects": objects}
                sample = Sample(index, "scene", out.rgb, K, Placed.tight(mask), Placed.tight(out.depth), instances,
                                params, scene_camera=SceneCamera(R, t, redraws))
                return add_keypoint_flags(sample, self.keypoints)
            why["no target visible"] = why.get("no target visible", 0) + 1
        log.warning("scenes/%06d: no view in %d draws (%s); the sample is skipped", index, sc.cameras.max_redraws + 1,
                    ", ".join(f"{k}: {n}" for k, n in why.items()))
        return None

    def _annotate(self, ids, R, t, K, setup: SetUp):
        """The instance mask and annotations of the targets that show, and
        which of the scene's objects each instance is (its index in ``objects``):
        whole silhouettes drawn for the targets that show only, all at once
        (:func:`~pvnet_data.generation.tiles.whole_silhouettes`)."""
        W, H = self.spec.camera.width, self.spec.camera.height
        T_cam_from_world = make_T(R, t)
        mask = np.zeros((H, W), np.uint16)
        shown = []
        for j in setup.targets:
            visible = ids == j + 1
            count = int(np.count_nonzero(visible))
            if count:
                T = T_cam_from_world @ setup.scene.objects[j].T_world_from_obj
                shown.append((j, setup.chosen[j].model, T[:3, :3], T[:3, 3], visible, count))
        wholes = whole_silhouettes(self.renderer, setup.scene, [s[:4] for s in shown], K, W, H)
        instances, objects = [], []
        for (j, model, R_obj, t_obj, visible, count), (px_count_all, bbox_obj) in zip(shown, wholes):
            px_all = max(px_count_all, count)
            if count < self.sc.min_visib_fract * px_all:
                continue
            mask[visible] = len(instances) + 1
            instances.append(instance_annotation(model.info.obj_id, R_obj, t_obj, K, model.info.keypoints_3d,
                                                 visible, px_all, bbox_obj))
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
