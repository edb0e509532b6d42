"""Render samples: one object at a sampled viewpoint, lit at random, over a
background; the ``renders`` part of ``pvnet-data render``.

Each sample's random draws come from its own generator
(:func:`pvnet_data.generation.sampling.sample_rng`), so a sample is the same
whatever the shard size, the number of workers or the order of work. The
object is rendered by tile (:mod:`pvnet_data.generation.tiles`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pvnet_data.assets.backgrounds import Backgrounds, spec_backgrounds
from pvnet_data.assets.models import ObjectModel, spec_models
from pvnet_data.generation.annotations import add_keypoint_flags, instance_annotation, model_keypoints
from pvnet_data.generation.jobs import PartPlan
from pvnet_data.generation.sampling import sample_lighting, sample_rng, sample_view
from pvnet_data.generation.materials import draw_material
from pvnet_data.generation.tiles import render_object, spec_renderer
from pvnet_data.placed import Placed
from pvnet_data.store.sample import Sample

__all__ = ["RenderContext", "render_context", "renders_plan"]


@dataclass
class RenderContext:
    """What a worker holds to make render samples: spec, models, renderer, backgrounds."""

    spec: object
    models: list[ObjectModel]
    renderer: object
    backgrounds: Backgrounds

    def __post_init__(self):
        self.keypoints = model_keypoints(self.models)

    def make_sample(self, index: int) -> Sample:
        spec = self.spec
        model = self.models[index // spec.renders.count]
        info = model.info
        W, H = spec.camera.width, spec.camera.height
        K = np.asarray(spec.camera.K, np.float64)
        rng = sample_rng(spec.seed, "renders", index)

        view = sample_view(rng, spec.renders.viewpoints, info.center_3d, K)
        R, t = view.R_cam_from_obj, view.t_cam_from_obj
        lighting = sample_lighting(rng, spec.renders.lighting, R @ info.center_3d + t)
        background, background_name = self.backgrounds.sample(rng, W, H)
        if spec.renders.lighting.environment > 0:  # the photo lights the object too (the paper's renders)
            lighting = replace(lighting, environment=background.copy(),
                               environment_strength=spec.renders.lighting.environment)
        materials = spec.renders.materials  # drawn last, and only when asked for: other samples keep their draws
        material = None if materials.is_default else draw_material(rng, materials)

        obj = render_object(self.renderer, model, R, t, K, W, H, lighting, material)
        rgb = background
        obj.rgb.draw_into(rgb, where=obj.visible)
        inst = instance_annotation(info.obj_id, R, t, K, info.keypoints_3d, obj.visible, obj.px_count_all,
                                   obj.bbox_obj, offset=(obj.x, obj.y))
        mask = Placed(obj.visible.astype(np.uint16), obj.x, obj.y, (H, W))
        params = {"view": view.params(), "lighting": lighting.params(), "background": background_name,
                  "obj_id": info.obj_id}
        if material is not None:
            params["material"] = material.params()
        sample = Sample(index, "render", rgb, K, mask, obj.depth, [inst], params)
        return add_keypoint_flags(sample, self.keypoints)


def render_context(spec, renderer_factory) -> RenderContext:
    """Worker-side context for the ``renders`` part."""
    models = spec_models(spec)
    renderer = spec_renderer(renderer_factory, spec)
    for m in models:
        renderer.add_object(m.info.obj_id, m.mesh)
    return RenderContext(spec, models, renderer, spec_backgrounds(spec))


def renders_plan(spec) -> PartPlan | None:
    """The ``renders`` part of a spec: ``renders.count`` per object; None for none."""
    total = spec.renders.count * len(spec.objects)
    if total <= 0:
        return None
    return PartPlan("renders", "render", total, spec.output.shard_size, render_context,
                    {"per_object": spec.renders.count, "exact_masks": True})
