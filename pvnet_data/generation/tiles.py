"""Rendering by tile: only the window that holds an object's projection.

The window is a square tile of a few fixed sizes (so that the renderer reuses
its contexts), rendered with the principal point shifted by the window's
integer offset: its pixels are exactly those of a full-frame render, and the
tile, which may reach beyond the image, gives the object's whole silhouette
(BOP's ``px_count_all``) in the same pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pvnet_data.assets.models import ObjectModel
from pvnet_data.errors import PvnetDataError
from pvnet_data.generation.annotations import projected_window
from pvnet_data.geometry import bop_bbox, shift_K
from pvnet_data.placed import Placed

__all__ = ["TILE_SIZES", "ObjectRender", "spec_renderer", "tile_window", "render_tile", "whole_silhouette",
           "render_object", "whole_silhouettes"]

#: Square tile sizes for window rendering; a larger window renders the full image.
TILE_SIZES = (64, 96, 128, 192, 256, 384, 512, 768, 1024, 1536, 2048)


@dataclass
class ObjectRender:
    """An object drawn alone, as the part of the image that holds it: the one
    layer type of every part (a render, a composite's pasted instance, a pool
    entry turned, a cut instance warped). Colour, depth and silhouette are
    placed in the same window; ``px_count_all`` and ``bbox_obj`` are its whole
    silhouette's pixel count and box (BOP's, also counting what lies outside
    the image or is hidden)."""

    rgb: Placed  # (h, w, 3) uint8, zeros off the object
    depth: Placed | None  # (h, w) float32, metres, 0 off the object; None for a cut instance without depth
    silhouette: Placed  # (h, w) bool: the object's pixels, inside the image
    px_count_all: int
    bbox_obj: list  # [x, y, w, h] of the whole silhouette in the image, not clipped

    @classmethod
    def from_depth(cls, rgb: Placed, depth: Placed, px_count_all: int, bbox_obj: list) -> "ObjectRender":
        """The render whose silhouette is where its depth is set."""
        return cls(rgb, depth, Placed(depth.crop > 0, depth.x, depth.y, depth.shape), px_count_all, bbox_obj)

    @property
    def x(self) -> int:
        return self.silhouette.x

    @property
    def y(self) -> int:
        return self.silhouette.y

    @property
    def visible(self) -> np.ndarray:
        """(h, w) bool: the silhouette inside the image."""
        return self.silhouette.crop


def spec_renderer(renderer_factory, spec):
    """A renderer for a spec's parts from ``renderer_factory``, which must be
    made for the spec's ``renders.renderer`` and ``renders.shading`` (the
    composition root's ``RendererFactory.for_spec``): a factory that names
    neither (a test's) renders with every backend's default, pbr shading."""
    backend = getattr(renderer_factory, "backend", None)
    shading = getattr(renderer_factory, "shading", "pbr")
    want = spec.renders
    if (backend is not None and backend != want.renderer) or shading != want.shading:
        raise PvnetDataError(f"the renderer factory renders with {backend or 'its own backend'} and {shading} "
                             f"shading, and the spec asks renders.renderer: {want.renderer}, renders.shading: "
                             f"{want.shading}; make the factory from the spec (RendererFactory.for_spec(spec))")
    return renderer_factory()


def tile_window(model: ObjectModel, R, t, K) -> tuple[int, int, int] | None:
    """``(tile, x0, y0)``: the side of the square tile that holds ``model``'s
    whole projection at (R, t) under K, and its top-left pixel in the image of
    K (possibly outside it); None when the projection is unbounded (a point at
    or behind the camera) or larger than the largest tile."""
    window = projected_window(model.hull_vertices, np.asarray(K, np.float64), R, t)
    if window is None:
        return None
    tile = next((s for s in TILE_SIZES if s >= max(window[2], window[3])), None)
    if tile is None:
        return None
    return tile, window[0] - (tile - window[2]) // 2, window[1] - (tile - window[3]) // 2


def render_tile(renderer, model: ObjectModel, R, t, K, lighting, material=None):
    """Render ``model`` into its tile (:func:`tile_window`): ``(RenderResult,
    x0, y0)`` with the tile's top-left pixel at (x0, y0) of the image of K;
    None when it has no tile."""
    K = np.asarray(K, np.float64)
    window = tile_window(model, R, t, K)
    if window is None:
        return None
    tile, x0, y0 = window
    return renderer.render(model.info.obj_id, R, t, shift_K(K, x0, y0), tile, tile, lighting, material), x0, y0


def whole_silhouette(renderer, model: ObjectModel, R, t, K) -> Placed | None:
    """The whole silhouette of ``model`` at (R, t) under K, a bool tile placed in
    the image of K (possibly reaching outside it), by a depth-only render; None
    when its projection is unbounded or larger than any tile."""
    tiled = render_tile(renderer, model, R, t, K, None)
    return None if tiled is None else Placed(tiled[0].mask, tiled[1], tiled[2])


def render_object(renderer, model: ObjectModel, R, t, K, width: int, height: int, lighting,
                  material=None) -> ObjectRender:
    """Render ``model`` at (R, t) under K into a ``width`` x ``height`` image,
    by tile when the projection is bounded (see the module docstring), of
    ``material`` (a :class:`~pvnet_data.generation.materials.Material`; None:
    the mesh's own)."""
    K = np.asarray(K, np.float64)
    tiled = render_tile(renderer, model, R, t, K, lighting, material)
    if tiled is None:  # unbounded or huge projection: full frame, whole silhouette as far as it is seen
        out = renderer.render(model.info.obj_id, R, t, K, width, height, lighting, material)
        visible = out.mask
        rgb = out.rgb if out.rgb is not None else np.zeros((height, width, 3), np.uint8)
        shape = (height, width)
        return ObjectRender.from_depth(Placed(rgb, 0, 0, shape), Placed(out.depth, 0, 0, shape),
                                       int(np.count_nonzero(visible)), bop_bbox(visible))
    out, x0, y0 = tiled
    whole = Placed(out.mask, x0, y0)
    depth = Placed(out.depth, x0, y0).inside(width, height)
    if out.rgb is not None:
        rgb = Placed(out.rgb, x0, y0).inside(width, height)
    else:
        rgb = Placed(np.zeros(depth.crop.shape + (3,), np.uint8), depth.x, depth.y, depth.shape)
    return ObjectRender.from_depth(rgb, depth, whole.count, whole.bbox())


def whole_silhouettes(renderer, scene, targets, K, width: int, height: int) -> list[tuple[int, list]]:
    """``(px_count_all, bbox_obj)`` of each of a scene's ``targets``, ``(j,
    model, R, t)``: ``scene.objects[j]``, an instance of ``model`` at (R, t)
    (camera from object) under K in a ``width`` x ``height`` view; the same
    numbers as :func:`render_object`'s depth-only render of it alone. A
    renderer that can draw an object of the scene it holds in that scene's
    own context (``render_scene_silhouette``, which gives the tile's depth
    or None) draws each target's tile there, one context for all of them;
    otherwise, or where it gives None, :func:`render_object` draws it."""
    K = np.asarray(K, np.float64)
    in_scene = getattr(renderer, "render_scene_silhouette", None)
    out = []
    for j, model, R, t in targets:
        window = tile_window(model, R, t, K) if in_scene is not None else None
        got = None if window is None else in_scene(scene, j, R, t, shift_K(K, window[1], window[2]), window[0],
                                                   window[0])
        if got is None:
            whole = render_object(renderer, model, R, t, K, width, height, None)
            out.append((whole.px_count_all, whole.bbox_obj))
        else:
            silhouette = Placed(got.mask, window[1], window[2])
            out.append((silhouette.count, silhouette.bbox()))
    return out
