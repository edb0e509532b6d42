"""Render samples: one object at a sampled viewpoint, lit at random, over a background.

Each sample's random draws come from its own generator, seeded from the spec's
root seed and the sample's index alone (``sample_rng``), so a sample is the
same whatever the shard size, the number of workers or the order of work.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .annotations import instance_annotation, silhouette_window
from .backgrounds import Backgrounds
from .geometry import bbox_xywh, shift_K
from .lighting import sample_lighting
from .models import ObjectModel
from .viewpoints import sample_view

#: Keys of the parts in the per-sample seed; never renumber them.
PART_KEYS = {"renders": 1, "composites": 2, "truncated": 3}
_CANVAS_STEP = 64
_CANVAS_MAX = 8192


def sample_rng(seed: int, part: str, index: int) -> np.random.Generator:
    """The generator of sample ``index`` of ``part``: independent of every other sample."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(PART_KEYS[part], index)))


def whole_silhouette(renderer, model: ObjectModel, R, t, K, width, height, visible) -> tuple[int, list[int]]:
    """Pixel count and ``[x, y, w, h]`` box of the object's whole silhouette, also
    the part outside the image: rendered on a larger canvas when the mesh's
    projection leaves the image, else the visible mask (nothing occludes a
    lone render)."""
    window = silhouette_window(model.vertices, K, R, t, width, height)
    if window is None:
        return int(np.count_nonzero(visible)), bbox_xywh(visible)
    x0, y0, w, h = window
    w = min(_CANVAS_MAX, -(-w // _CANVAS_STEP) * _CANVAS_STEP)
    h = min(_CANVAS_MAX, -(-h // _CANVAS_STEP) * _CANVAS_STEP)
    full = renderer.render(model.info.obj_id, R, t, shift_K(K, x0, y0), w, h, None).mask
    x, y, bw, bh = bbox_xywh(full)
    box = [x + x0, y + y0, bw, bh] if bw > 0 else [-1, -1, -1, -1]
    return int(np.count_nonzero(full)), box


@dataclass
class RenderContext:
    """What a worker holds to make render samples: spec, models, renderer, backgrounds."""

    spec: object
    models: list[ObjectModel]
    renderer: object
    backgrounds: Backgrounds

    def make_sample(self, index: int) -> dict:
        spec = self.spec
        per_object = spec.renders.count
        model = self.models[index // per_object]
        info = model.info
        W, H = spec.camera.width, spec.camera.height
        K = np.asarray(spec.camera.K, np.float64)
        rng = sample_rng(spec.seed, "renders", index)

        view = sample_view(rng, spec.renders.viewpoints, info.center_3d, K)
        R, t = view.R_cam_from_obj, view.t_cam_from_obj
        lighting = sample_lighting(rng, spec.renders.lighting, R @ info.center_3d + t)
        background, background_name = self.backgrounds.sample(rng, W, H)

        out = self.renderer.render(info.obj_id, R, t, K, W, H, lighting)
        visible = out.mask
        rgb = np.where(visible[..., None], out.rgb, background)
        px_all, bbox_obj = whole_silhouette(self.renderer, model, R, t, K, W, H, visible)
        inst = instance_annotation(info.obj_id, R, t, K, info.keypoints_3d, visible, px_all, bbox_obj)
        return {
            "index": index, "kind": "render", "rgb": rgb, "depth": out.depth,
            "mask": visible.astype(np.uint16), "K": K, "instances": [inst],
            "params": {"view": view.params(), "lighting": lighting.params(), "background": background_name,
                       "obj_id": info.obj_id},
        }
