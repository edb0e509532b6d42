"""Render samples: one object at a sampled viewpoint, lit at random, over a background.

Each sample's random draws come from its own generator, seeded from the spec's
root seed and the sample's index alone (``sample_rng``), so a sample is the
same whatever the shard size, the number of workers or the order of work.

Only the window that holds the object's projection is rendered (a square
tile of a few fixed sizes, so that the renderer reuses its contexts), with
the principal point shifted by the window's integer offset: the pixels are
exactly those of a full-frame render, and the tile, which may reach beyond
the image, gives the object's whole silhouette (BOP's ``px_count_all``) in
the same pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pvnet_data.generation.annotations import instance_annotation, projected_window
from pvnet_data.assets.backgrounds import Backgrounds
from pvnet_data.geometry import bbox_xywh, shift_K
from pvnet_data.generation.sampling import sample_lighting
from pvnet_data.assets.models import ObjectModel
from pvnet_data.store.shards import Boxed
from pvnet_data.generation.sampling import sample_view

#: Keys of the parts in the per-sample seed; never renumber them.
PART_KEYS = {"renders": 1, "composites": 2, "truncated": 3}
#: Square tile sizes for window rendering; a larger window renders the full image.
TILE_SIZES = (64, 96, 128, 192, 256, 384, 512, 768, 1024, 1536, 2048)


def sample_rng(seed: int, part: str, index: int) -> np.random.Generator:
    """The generator of sample ``index`` of ``part``: independent of every other sample."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(PART_KEYS[part], index)))


@dataclass
class ObjectRender:
    """An object rendered alone, as the part of the image that holds it (a box
    at (x, y) of the full image; zero outside it), with its whole silhouette."""

    rgb: np.ndarray  # (h, w, 3) uint8, zeros off the object
    depth: np.ndarray  # (h, w) float32, metres, 0 off the object
    x: int
    y: int
    shape: tuple  # (H, W) of the full image
    px_count_all: int
    bbox_obj: list  # [x, y, w, h] of the whole silhouette in the image, not clipped

    @property
    def visible(self) -> np.ndarray:
        """(h, w) bool: the silhouette inside the image."""
        return self.depth > 0

    def paste(self, image: np.ndarray) -> None:
        """Draw the object's pixels over ``image`` (H, W, 3) in place."""
        region = image[self.y:self.y + self.rgb.shape[0], self.x:self.x + self.rgb.shape[1]]
        m = self.visible
        region[m] = self.rgb[m]


def render_tile(renderer, model: ObjectModel, R, t, K, lighting):
    """Render ``model`` into the square tile that holds its whole projection:
    ``(RenderResult, x0, y0)`` with the tile's top-left pixel at (x0, y0) of the
    image of K (possibly outside it); None when the projection is unbounded
    (a point at or behind the camera) or larger than the largest tile."""
    K = np.asarray(K, np.float64)
    window = projected_window(model.hull_vertices, K, R, t)
    if window is None:
        return None
    tile = next((s for s in TILE_SIZES if s >= max(window[2], window[3])), None)
    if tile is None:
        return None
    x0 = window[0] - (tile - window[2]) // 2
    y0 = window[1] - (tile - window[3]) // 2
    return renderer.render(model.info.obj_id, R, t, shift_K(K, x0, y0), tile, tile, lighting), x0, y0


@dataclass
class Silhouette:
    """An object's whole silhouette: a tile whose top-left pixel is at (x0, y0)
    of the image (possibly outside it), so that parts outside the image count."""

    mask: np.ndarray  # (s, s) bool
    x0: int
    y0: int

    @property
    def count(self) -> int:
        return int(np.count_nonzero(self.mask))

    def bbox(self, dx: int = 0, dy: int = 0) -> list[int]:
        """BOP's ``bbox_obj`` in the image, or in a crop of it whose top-left pixel is (dx, dy)."""
        bx, by, bw, bh = bbox_xywh(self.mask)
        return [bx + self.x0 - dx, by + self.y0 - dy, bw, bh] if bw > 0 else [-1, -1, -1, -1]


def whole_silhouette(renderer, model: ObjectModel, R, t, K) -> Silhouette | None:
    """The whole silhouette of ``model`` at (R, t) under K, by a depth-only tile
    render; None when its projection is unbounded or larger than any tile."""
    tiled = render_tile(renderer, model, R, t, K, None)
    return None if tiled is None else Silhouette(tiled[0].mask, tiled[1], tiled[2])


def render_object(renderer, model: ObjectModel, R, t, K, width: int, height: int, lighting) -> ObjectRender:
    """Render ``model`` at (R, t) under K into a ``width`` x ``height`` image,
    by tile when the projection is bounded (see the module docstring)."""
    K = np.asarray(K, np.float64)
    tiled = render_tile(renderer, model, R, t, K, lighting)
    if tiled is None:  # unbounded or huge projection: full frame, whole silhouette as far as it is seen
        out = renderer.render(model.info.obj_id, R, t, K, width, height, lighting)
        visible = out.mask
        rgb = out.rgb if out.rgb is not None else np.zeros((height, width, 3), np.uint8)
        return ObjectRender(rgb, out.depth, 0, 0, (height, width), int(np.count_nonzero(visible)),
                            bbox_xywh(visible))
    out, x0, y0 = tiled
    whole = Silhouette(out.mask, x0, y0)
    tile = whole.mask.shape[0]
    # Keep the part of the tile that lies inside the image.
    ix0, iy0 = min(max(0, x0), width), min(max(0, y0), height)
    ix1, iy1 = max(min(width, x0 + tile), ix0), max(min(height, y0 + tile), iy0)
    src = (slice(iy0 - y0, iy1 - y0), slice(ix0 - x0, ix1 - x0))
    rgb = out.rgb[src] if out.rgb is not None else np.zeros((iy1 - iy0, ix1 - ix0, 3), np.uint8)
    return ObjectRender(rgb, out.depth[src], ix0, iy0, (height, width), whole.count, whole.bbox())


@dataclass
class RenderContext:
    """What a worker holds to make render samples: spec, models, renderer, backgrounds."""

    spec: object
    models: list[ObjectModel]
    renderer: object
    backgrounds: Backgrounds

    def make_sample(self, index: int) -> dict:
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

        obj = render_object(self.renderer, model, R, t, K, W, H, lighting)
        rgb = background
        obj.paste(rgb)
        visible = obj.visible
        inst = instance_annotation(info.obj_id, R, t, K, info.keypoints_3d, visible, obj.px_count_all,
                                   obj.bbox_obj, offset=(obj.x, obj.y))
        return {
            "index": index, "kind": "render", "rgb": rgb, "depth": Boxed(obj.depth, obj.x, obj.y, (H, W)),
            "mask": Boxed(visible.astype(np.uint16), obj.x, obj.y, (H, W)), "K": K, "instances": [inst],
            "params": {"view": view.params(), "lighting": lighting.params(), "background": background_name,
                       "obj_id": info.obj_id},
        }
