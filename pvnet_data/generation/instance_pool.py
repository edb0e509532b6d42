"""Instance pools for composites: a rendered instance pasted into several composites.

Cut, Paste and Learn (Dwibedi et al., 2017) pastes each object crop into many
images, each time at a new place and rotation. ``composites.pool: {uses: U,
block: B}`` does the same with the rendered instances of composites, keeping
every pose exact:

* **Turning the camera.** A pool entry is the object rendered with its centre
  on the optical axis, from a view direction, distance (over a drawn scale)
  and lighting drawn as for a fresh instance. To paste it, the composite draws
  where its centre lands and its roll, as for a fresh instance. The pose that
  puts it there, from the same direction and distance
  (:func:`pvnet_data.generation.sampling.pose_from_view`), differs from the
  entry's by a rotation of the camera about its own centre, ``R_turn``, alone:
  the new pose is ``(R_turn R, R_turn t)``. Every ray through the camera's
  centre keeps what it sees and only changes pixel, so the new image is the
  entry's mapped by the homography ``H = K R_turn K^-1``, for any scene. The
  lights turn with the camera, so the lighting, relative to the object and the
  camera, is as it was drawn.
* **Resampling.** The pixels are resampled (:func:`turn_camera`): silhouette and
  depth by nearest neighbour (a pixel shows the surface point of the nearest
  source pixel, its depth taken to the new optical axis, ``z' = z / q_3`` with
  ``q = H^-1 (u, v, 1)``), colour bilinearly from an entry whose ring of one
  pixel around the silhouette carries object colours (:func:`extend_edges`),
  so that no background is mixed in at the rim. That sampling is all that differs from rendering at the new pose:
  the silhouettes agree up to boundary pixels; depth agrees to the surface's
  slope over half a pixel.
* **Pools.** Composites are taken in blocks of B consecutive indices. For each
  object (and distractor mesh), block b has ``ceil(E / U)`` entries, where E is
  how many instances of it the block's composites are expected to draw; an
  instance takes one of them at random. Each entry is drawn from its own seed
  (:func:`pvnet_data.generation.sampling.pool_rng`) and rendered when first
  used, so a sample is the same whichever worker makes it and in whatever
  order. A worker keeps the entries of its last two blocks.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from pvnet_data.assets.models import ObjectModel
from pvnet_data.generation.sampling import Lighting, pool_rng, pose_from_view, sample_directions, sample_lighting
from pvnet_data.generation.materials import draw_material
from pvnet_data.generation.tiles import TILE_SIZES, ObjectRender, render_tile
from pvnet_data.generation.warp import warp_box, warp_placed
from pvnet_data.geometry import pixel_extent
from pvnet_data.placed import Placed

__all__ = ["PoolEntry", "InstancePool", "turn_camera", "extend_edges"]

#: Blocks of entries a worker keeps.
_KEPT_BLOCKS = 2

#: A turn that leaves a corner of the silhouette's box at less than this share
#: of its depth (within about 84 degrees of grazing it) is refused: the image
#: would stretch without bound; the instance is rendered afresh instead.
MIN_DEPTH_RATIO = 0.1


def turn_camera(rgb: Placed, depth: Placed, K: np.ndarray, R_turn: np.ndarray, width: int,
                height: int, extent: tuple[int, int, int, int] | None = None) -> ObjectRender | None:
    """A rendered tile or a crop of one (``rgb`` (h, w, 3) uint8, its ring of
    one pixel around the silhouette filled with object colours by
    :func:`extend_edges`, and ``depth`` (h, w) float32 metres, 0 off the object,
    placed at the same pixel of the image of ``K``) as the camera sees it
    after turning by ``R_turn`` about its centre (new camera frame from old):
    placed in a ``width`` x ``height`` image of the same K, with the whole
    silhouette's count and box. None when the turn would graze the object
    (a corner of its box nearer than :data:`MIN_DEPTH_RATIO` of its depth, or
    behind the camera), stretch it past the largest tile, or the tile is empty.
    ``extent``: the silhouette's ``pixel_extent`` in the crop, when the caller
    has it (a pool entry keeps it for all its uses)."""
    K = np.asarray(K, np.float64)
    (fx, skew, cx), (_, fy, cy) = K[0], K[1]
    K_inv = np.array([[1.0 / fx, -skew / (fx * fy), (skew * cy - cx * fy) / (fx * fy)],
                      [0.0, 1.0 / fy, -cy / fy], [0.0, 0.0, 1.0]])
    H = K @ R_turn @ K_inv  # old pixel -> new pixel
    H_inv = K @ R_turn.T @ K_inv  # unnormalized: its third row gives each new pixel's depth scale
    x, y, w, h = pixel_extent(depth.crop > 0) if extent is None else extent
    if w <= 0:
        return None
    lo, hi, scale = warp_box(H, depth.x + x, depth.y + y, w, h)
    # scale is each corner's new depth over its old: near 0, the turn grazes the object.
    if np.any(scale < MIN_DEPTH_RATIO):
        return None
    # All corners in front: the box maps to the convex hull of its corners' images.
    bw, bh = int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)
    if max(bw, bh) > TILE_SIZES[-1]:  # stretched past any tile: render it instead
        return None
    box = (int(lo[0]), int(lo[1]), bw, bh)
    x, y, w, h = _with_ring(x, y, w, h, depth.crop.shape)  # for the colour's bilinear taps
    window = np.s_[y:y + h, x:x + w]
    z = warp_placed(Placed(depth.crop[window], depth.x + x, depth.y + y), box, cv2.INTER_NEAREST,
                    src_from_dst=H_inv).crop
    us = np.arange(lo[0], lo[0] + bw, dtype=np.float64)
    vs = np.arange(lo[1], lo[1] + bh, dtype=np.float64)
    q3 = H_inv[2, 0] * us[None, :] + H_inv[2, 1] * vs[:, None] + H_inv[2, 2]
    on = z > 0
    z = np.where(on, z / q3, 0.0).astype(np.float32)
    # Colour: bilinear; the ring around the silhouette carries object colours
    # (extend_edges), so no background is mixed in at the rim.
    out = warp_placed(Placed(rgb.crop[window], rgb.x + x, rgb.y + y), box, cv2.INTER_LINEAR,
                      src_from_dst=H_inv, border=cv2.BORDER_REPLICATE).crop
    on8 = on.view(np.uint8)  # 0 or 1
    out *= cv2.merge((on8, on8, on8))  # off the object zeroed (a same-shape product: numpy's broadcast is slower)
    whole = Placed(on, box[0], box[1])
    return ObjectRender.from_depth(Placed(out, box[0], box[1]).inside(width, height),
                                   Placed(z, box[0], box[1]).inside(width, height), whole.count, whole.bbox())


def _with_ring(x: int, y: int, w: int, h: int, shape) -> tuple[int, int, int, int]:
    """The box (x, y, w, h) grown by a ring of one pixel, inside an array of ``shape``."""
    x, y = max(0, x - 1), max(0, y - 1)
    return x, y, min(shape[1] - x, w + 2), min(shape[0] - y, h + 2)


def extend_edges(rgb: np.ndarray, silhouette: np.ndarray) -> np.ndarray:
    """``rgb`` with each pixel just outside ``silhouette`` (an 8-neighbour of it)
    set to the mean colour of its neighbours on the object, so that bilinear
    sampling next to the rim mixes object colours only (no dark fringe)."""
    sil = silhouette.astype(np.float32)
    weight = cv2.boxFilter(sil, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    ring = (weight > 0) & ~silhouette
    if not ring.any():
        return rgb
    total = cv2.boxFilter(rgb.astype(np.float32) * sil[..., None], -1, (3, 3), normalize=False,
                          borderType=cv2.BORDER_CONSTANT)
    out = rgb.copy()
    out[ring] = np.clip(total[ring] / weight[ring][:, None] + 0.5, 0, 255).astype(np.uint8)
    return out


@dataclass(frozen=True)
class PoolEntry:
    """One rendered instance of a pool: its silhouette's box of the rendered
    tile with a ring of one pixel (colours extended into it), colour and depth
    placed at the same pixel of the image, the pose it was rendered at (centre
    on the optical axis, no roll) and the view it came from."""

    rgb: Placed  # (h, w, 3) uint8, the ring extended
    depth: Placed  # (h, w) float32, 0 off the object
    R: np.ndarray
    t: np.ndarray
    direction: np.ndarray  # (3,) object centre to camera, object frame
    elevation_deg: float
    azimuth_deg: float
    distance_m: float
    lighting: Lighting  # in the frame of the camera it was rendered from
    extent: tuple[int, int, int, int] | None = None  # the silhouette's pixel_extent in the crop, for turn_camera


class InstancePool:
    """The pools of one worker's composites (module docstring)."""

    def __init__(self, spec, renderer, models: list[ObjectModel], distractors: list[ObjectModel]):
        self.spec, self.comp = spec, spec.composites
        self.renderer = renderer
        self.models, self.distractors = models, distractors
        self.total = self.comp.count * len(models)
        self._model_index = {m.info.obj_id: k for k, m in enumerate(models)}
        self._blocks: "OrderedDict[int, dict]" = OrderedDict()

    def block_of(self, index: int) -> int:
        return index // self.comp.pool.block

    def entry_count(self, block: int, model: ObjectModel) -> int:
        """Entries of ``model`` in ``block``: its expected draws there over ``uses``."""
        comp = self.comp
        first = block * comp.pool.block
        n = max(0, min(first + comp.pool.block, self.total) - first)
        k = self._model_index.get(model.info.obj_id)
        if k is None:  # a distractor
            expected = n * (comp.distractors.count[0] + comp.distractors.count[1]) / 2 / len(self.distractors)
        else:
            # Heads: composites [k count, (k + 1) count) start with model k.
            heads = max(0, min(first + n, (k + 1) * comp.count) - max(first, k * comp.count))
            expected = heads + n * ((comp.instances[0] + comp.instances[1]) / 2 - 1) / len(self.models)
        return max(1, math.ceil(expected / comp.pool.uses))

    def draw(self, rng: np.random.Generator, index: int, model: ObjectModel) -> tuple[int, int, PoolEntry | None]:
        """An entry of ``model`` for composite ``index``: ``(block, entry number,
        entry)``, the entry None when it has no tile (too near to tile)."""
        block = self.block_of(index)
        j = int(rng.integers(self.entry_count(block, model)))
        return block, j, self.entry(block, model, j)

    def entry(self, block: int, model: ObjectModel, j: int) -> PoolEntry | None:
        entries = self._blocks.get(block)
        if entries is None:
            entries = self._blocks[block] = {}
            while len(self._blocks) > _KEPT_BLOCKS:
                self._blocks.popitem(last=False)
        else:
            self._blocks.move_to_end(block)
        key = (model.info.obj_id, j)
        if key not in entries:
            entries[key] = self._render(block, model, j)
        return entries[key]

    def _render(self, block: int, model: ObjectModel, j: int) -> PoolEntry | None:
        spec, comp = self.spec, self.comp
        rng = pool_rng(spec.seed, block, model.info.obj_id, j)
        vp = spec.composite_viewpoints
        K = np.asarray(spec.camera.K, np.float64)
        d, el, az = sample_directions(rng, 1, vp.elevation_deg, vp.azimuth_deg)
        distance = float(rng.uniform(*vp.distance_m)) / float(rng.uniform(*comp.scale))
        R, t = pose_from_view(d[0], 0.0, distance, model.info.center_3d, K)
        lighting = sample_lighting(rng, spec.composite_lighting, R @ model.info.center_3d + t)
        materials = spec.composite_materials
        material = None if materials.is_default else draw_material(rng, materials)
        tiled = render_tile(self.renderer, model, R, t, K, lighting, material)
        if tiled is None:
            return None
        out, x0, y0 = tiled
        sil = out.depth > 0
        x, y, w, h = pixel_extent(sil)
        if w <= 0:
            return None
        x, y, w, h = _with_ring(x, y, w, h, sil.shape)  # the tile has a margin around the projection
        box = np.s_[y:y + h, x:x + w]
        return PoolEntry(Placed(extend_edges(out.rgb[box], sil[box]), x0 + x, y0 + y),
                         Placed(out.depth[box], x0 + x, y0 + y), R, t, d[0], float(el[0]), float(az[0]), distance,
                         lighting, tuple(pixel_extent(sil[box])))
