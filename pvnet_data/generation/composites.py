"""Cut-and-Paste composites (Dwibedi et al., 2017): several object instances
pasted onto a background photo, occluding each other.

How they occlude is ``composites.occlusion``: by ``depth`` (the default for
rendered instances: a z-buffer, so the nearest surface shows at each pixel and
the stored depth is that surface's, as BOP's depth-based visibility expects) or
in the paper's ``random`` 2D order (the default, and the only choice, for cut
instances, which each keep their own K and so have no common depth).

Every instance keeps an exact pose. Instances come from one of two sources:

* ``render``: a fresh render at a random pose, placed in the image by the pose
  itself (the camera turns about its centre until the object lands on the
  drawn pixel; scale divides the distance; the in-plane angle rolls the
  camera), so its intrinsics are the image's K.
  With ``pool: {uses, block}``, each such render is pasted into ``uses``
  composites on average, turned each time to a new place and roll by rotating
  the camera about its centre: exact poses, resampled pixels
  (:mod:`pvnet_data.generation.instance_pool`).
* a data set: an instance cut by its mask from a sample of another data set
  (for example imported real images) and warped by the affine map
  ``M = A K Rz K^-1``: ``K Rz K^-1`` is exactly what rolling the camera by the
  in-plane angle about its optical axis does to the image (for any fx, fy), and
  ``A`` scales by s and shifts. The instance's pose becomes ``(Rz R, Rz t)`` and
  its intrinsics ``A K``, so that projecting its model lands on its pixels;
  depth is unchanged by either.

The stored mask is each instance's *visible* pixels; ``px_count_all`` is its
whole silhouette rendered from the mesh (also the parts outside the image or
hidden); instances below ``min_visib_fract`` make the layout be drawn again
(``below_min: redraw``, up to ``max_redraws`` times) or are dropped from the
annotations (``drop``, or when the redraws run out).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from pvnet_data.assets.backgrounds import Backgrounds, spec_backgrounds
from pvnet_data.assets.models import ObjectModel, distractors_digest, spec_distractors, spec_models
from pvnet_data.errors import DatasetError
from pvnet_data.generation.annotations import add_keypoint_flags, instance_annotation, model_keypoints
from pvnet_data.generation.blending import paste
from pvnet_data.generation.instance_pool import InstancePool, turn_camera
from pvnet_data.generation.jobs import PartPlan
from pvnet_data.generation.sampling import pose_from_view, sample_directions, sample_lighting, sample_rng
from pvnet_data.generation.materials import draw_material
from pvnet_data.generation.tiles import ObjectRender, render_object, spec_renderer
from pvnet_data.generation.warp import warp_box, warp_placed
from pvnet_data.geometry import bop_bbox_extent, rotation_about_axis
from pvnet_data.placed import Placed
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import shards_digest
from pvnet_data.store.sample import Sample

__all__ = ["CompositeContext", "composite_context", "composites_plan", "composites_assets", "open_source",
           "too_hidden", "DISTRACTOR_ID_BASE"]

#: Renderer ids of distractor meshes start here, clear of any object id.
DISTRACTOR_ID_BASE = 1_000_000


@dataclass
class Layer:
    """One pasted thing: what is drawn (its colour, depth and silhouette,
    placed in the image), its pose and how it was made."""

    drawn: ObjectRender
    obj_id: int | None  # None for a distractor
    R: np.ndarray
    t: np.ndarray
    K: np.ndarray
    params: dict = field(default_factory=dict)
    visible: np.ndarray | None = None  # the silhouette's crop less what the layers above cover

    @property
    def silhouette(self) -> Placed:
        return self.drawn.silhouette

    @property
    def px_count_all(self) -> int:
        return self.drawn.px_count_all


def distractor_digests(spec) -> dict:
    """The digest of the distractor files (a folder's meshes, or a BOP models
    folder's), for the spec hash; empty without distractors."""
    comp = spec.composites
    digest = None if comp is None else distractors_digest(spec, comp.distractors)
    return {} if digest is None else {"distractors": digest}


def source_digest(spec) -> str:
    ds = open_dataset(spec.resolve(Path(spec.composites.source)))
    return shards_digest(hashlib.sha256(), ds.manifest, ds.parts).hexdigest()


def composites_assets(spec) -> dict:
    """What the composites of a spec depend on beyond the spec: its distractor
    meshes and its source data set (for the spec hash); empty without composites."""
    if spec.composites is None:
        return {}
    assets = distractor_digests(spec)
    if spec.composites.source != "render":
        assets["composites_source"] = source_digest(spec)
    return assets


class CompositeContext:
    """What a worker holds to make composites."""

    def __init__(self, spec, models: list[ObjectModel], distractors: list[ObjectModel], renderer,
                 backgrounds: Backgrounds, source=None, eligible=None):
        self.spec, self.comp = spec, spec.composites
        self.models = models
        self.by_id = {m.info.obj_id: m for m in models}
        self.keypoints = model_keypoints(models)
        self.distractors = distractors
        self.renderer = renderer
        self.backgrounds = backgrounds
        self.source = source
        self.eligible = eligible
        self.pool = InstancePool(spec, renderer, models, distractors) if self.comp.pool is not None else None

    @classmethod
    def create(cls, spec, renderer_factory) -> "CompositeContext":
        comp = spec.composites
        models = spec_models(spec)
        distractors = spec_distractors(spec, comp.distractors, DISTRACTOR_ID_BASE)
        renderer = spec_renderer(renderer_factory, spec)
        for m in models + distractors:
            renderer.add_object(m.info.obj_id, m.mesh)
        source = eligible = None
        if comp.source != "render":
            source, eligible = open_source(spec, models)
        return cls(spec, models, distractors, renderer, spec_backgrounds(spec), source, eligible)

    # -- layers ------------------------------------------------------------------

    def _render_layer(self, rng, model: ObjectModel, annotated: bool) -> Layer:
        """A fresh render at a random pose (module docstring)."""
        spec, comp = self.spec, self.comp
        W, H = spec.camera.width, spec.camera.height
        K = np.asarray(spec.camera.K, np.float64)
        vp = spec.composite_viewpoints
        d, el, az = sample_directions(rng, 1, vp.elevation_deg, vp.azimuth_deg)
        inplane = float(rng.uniform(*vp.inplane_deg) + rng.uniform(*comp.inplane_deg))
        scale = float(rng.uniform(*comp.scale))
        distance = float(rng.uniform(*vp.distance_m)) / scale
        center_px = rng.uniform([0.0, 0.0], [W, H])
        R, t = pose_from_view(d[0], inplane, distance, model.info.center_3d, K, center_px)
        lighting = sample_lighting(rng, spec.composite_lighting, R @ model.info.center_3d + t)
        materials = spec.composite_materials  # drawn only when asked for: other layouts keep their draws
        material = None if materials.is_default else draw_material(rng, materials)
        obj = render_object(self.renderer, model, R, t, K, W, H, lighting, material)
        params = {"source": "render", "elevation_deg": float(el[0]), "azimuth_deg": float(az[0]),
                  "inplane_deg": inplane, "distance_m": distance, "center_px": center_px.tolist()}
        if material is not None:
            params["material"] = material.params()
        return Layer(obj, model.info.obj_id if annotated else None, R, t, K, params)

    def _pooled_layer(self, rng, index: int, model: ObjectModel, annotated: bool) -> Layer:
        """An entry of the instance pool turned to a random place and roll
        (:mod:`pvnet_data.generation.instance_pool`)."""
        spec, comp = self.spec, self.comp
        W, H = spec.camera.width, spec.camera.height
        K = np.asarray(spec.camera.K, np.float64)
        vp = spec.composite_viewpoints
        block, j, entry = self.pool.draw(rng, index, model)
        inplane = float(rng.uniform(*vp.inplane_deg) + rng.uniform(*comp.inplane_deg))
        center_px = rng.uniform([0.0, 0.0], [W, H])
        params = {"source": "pool", "entry": [block, j], "inplane_deg": inplane, "center_px": center_px.tolist()}
        obj = None
        if entry is not None:
            R, t = pose_from_view(entry.direction, inplane, entry.distance_m, model.info.center_3d, K, center_px)
            obj = turn_camera(entry.rgb, entry.depth, K, R @ entry.R.T, W, H, entry.extent)
            params.update(elevation_deg=entry.elevation_deg, azimuth_deg=entry.azimuth_deg,
                          distance_m=entry.distance_m)
        if obj is None:  # too near to tile or to turn: a fresh render in its place
            return self._render_layer(rng, model, annotated)
        return Layer(obj, model.info.obj_id if annotated else None, R, t, K, params)

    def _cut_layer(self, rng) -> Layer:
        """An instance cut from the source data set, warped exactly (module docstring)."""
        spec, comp = self.spec, self.comp
        W, H = spec.camera.width, spec.camera.height
        si, ii = self.eligible[int(rng.integers(len(self.eligible)))]
        sample = self.source[si]
        inst = sample["instances"][ii]
        model = self.by_id[inst["obj_id"]]
        x, y, w, h = bop_bbox_extent(inst["bbox_visib"])
        sil = sample["mask"][y:y + h, x:x + w] == ii + 1
        rgb = sample["rgb"][y:y + h, x:x + w]
        depth = sample["depth"][y:y + h, x:x + w] if sample["depth"] is not None else None
        theta = float(rng.uniform(*comp.inplane_deg))
        s = float(rng.uniform(*comp.scale))
        K = np.asarray(inst["K"], np.float64)
        Rz = rotation_about_axis([0.0, 0.0, 1.0], np.radians(theta))
        roll = K @ Rz @ np.linalg.inv(K)  # image of rolling the camera about its optical axis
        lin = np.diag([s, s, 1.0]) @ roll
        ys, xs = np.nonzero(sil)
        centroid = np.array([xs.mean() + x, ys.mean() + y, 1.0])
        target = rng.uniform([0.0, 0.0], [W, H])
        A = np.diag([s, s, 1.0])
        A[:2, 2] = target - (lin @ centroid)[:2]
        M = A @ roll  # source pixel -> composite pixel
        lo, hi, _ = warp_box(M, x, y, w, h, affine=True)
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, [W - 1, H - 1])
        R2, t2 = Rz @ inst["R"], Rz @ inst["t"]
        K2 = A @ K
        if np.any(hi < lo):  # lands outside the image entirely
            empty = ObjectRender(Placed(np.zeros((0, 0, 3), np.uint8), 0, 0, (H, W)), None,
                                 Placed(np.zeros((0, 0), bool), 0, 0, (H, W)), 1, [-1, -1, -1, -1])
            return Layer(empty, inst["obj_id"], R2, t2, K2, {"source": "cut"})
        box = (int(lo[0]), int(lo[1]), int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1))
        out_rgb = warp_placed(Placed(rgb, x, y, (H, W)), box, cv2.INTER_LINEAR, affine=True, dst_from_src=M)
        out_sil = warp_placed(Placed(sil.astype(np.uint8), x, y, (H, W)), box, cv2.INTER_NEAREST, affine=True,
                              dst_from_src=M).crop > 0
        out_depth = None
        if depth is not None:
            warped = warp_placed(Placed(np.asarray(depth, np.float32), x, y, (H, W)), box, cv2.INTER_NEAREST,
                                 affine=True, dst_from_src=M)
            out_depth = Placed(warped.crop * out_sil, box[0], box[1], (H, W))
        whole = render_object(self.renderer, model, R2, t2, K2, W, H, None)
        px_all = max(whole.px_count_all, int(np.count_nonzero(out_sil)))
        drawn = ObjectRender(out_rgb, out_depth, Placed(out_sil, box[0], box[1], (H, W)), px_all, whole.bbox_obj)
        return Layer(drawn, inst["obj_id"], R2, t2, K2, {"source": "cut", "from": sample["id"], "instance": ii,
                                                        "scale": s, "inplane_deg": theta,
                                                        "center_px": target.tolist()})

    def _instance_layer(self, rng, index: int, model: ObjectModel, annotated: bool) -> Layer:
        if self.pool is not None:
            return self._pooled_layer(rng, index, model, annotated)
        return self._render_layer(rng, model, annotated)

    def _layout(self, rng, index: int) -> list[Layer]:
        comp = self.comp
        n = int(rng.integers(comp.instances[0], comp.instances[1] + 1))
        first = self.models[index // comp.count]  # each object heads `count` composites
        layers = []
        for k in range(n):
            if self.source is not None:
                layers.append(self._cut_layer(rng))
            else:
                model = first if k == 0 else self.models[int(rng.integers(len(self.models)))]
                layers.append(self._instance_layer(rng, index, model, True))
        if self.distractors:
            for _ in range(int(rng.integers(comp.distractors.count[0], comp.distractors.count[1] + 1))):
                model = self.distractors[int(rng.integers(len(self.distractors)))]
                layers.append(self._instance_layer(rng, index, model, False))
                if model.origin is not None:  # a BOP folder's object: which one, in the layer's params
                    layers[-1].params["distractor"] = model.origin
        order = rng.permutation(len(layers))  # random 2D order: later layers are in front
        layers = [layers[i] for i in order]
        if comp.occlusion_mode == "depth":
            return occlude_by_depth(layers)
        x0, y0, w, h = union_box([layer.silhouette for layer in layers])
        occupied = np.zeros((h, w), bool)
        for layer in reversed(layers):
            sil = layer.silhouette
            region = occupied[sil.y - y0:sil.y - y0 + sil.height, sil.x - x0:sil.x - x0 + sil.width]
            layer.visible = sil.crop & ~region
            region |= sil.crop
        return layers

    def _too_hidden(self, layer: Layer) -> bool:
        return too_hidden(layer, self.comp.min_visib_fract)

    def make_sample(self, index: int) -> Sample:
        spec, comp = self.spec, self.comp
        W, H = spec.camera.width, spec.camera.height
        rng = sample_rng(spec.seed, "composites", index)
        background, background_name = self.backgrounds.sample(rng, W, H)
        redraws = 0
        while True:
            layers = self._layout(rng, index)
            if comp.below_min == "drop" or redraws >= comp.max_redraws \
                    or not any(self._too_hidden(layer) for layer in layers):
                break
            redraws += 1

        image = background
        # Mask and depth cover the layers' union only, placed in the image.
        ux, uy, uw, uh = union_box([layer.silhouette for layer in layers])
        depth = np.zeros((uh, uw), np.float32)
        mask = np.zeros((uh, uw), np.uint16)
        instances, layer_params = [], []
        by_depth = comp.occlusion_mode == "depth"
        for layer in layers:
            mode = comp.blending[int(rng.integers(len(comp.blending)))]
            # By depth, layers come far to near and each shows only where it is the nearest surface.
            drawn = layer.visible if by_depth else layer.silhouette.crop
            blend = paste(image, layer.drawn.rgb, drawn, mode, rng)
            sil = layer.silhouette
            window = np.s_[sil.y - uy:sil.y - uy + sil.height, sil.x - ux:sil.x - ux + sil.width]
            if layer.drawn.depth is not None:
                depth[window][drawn] = layer.drawn.depth.crop[drawn]
            kept = layer.obj_id is not None and not self._too_hidden(layer)
            if kept:
                mask[window][layer.visible] = len(instances) + 1
                model = self.by_id[layer.obj_id]
                instances.append(instance_annotation(layer.obj_id, layer.R, layer.t, layer.K,
                                                     model.info.keypoints_3d, layer.visible, layer.px_count_all,
                                                     layer.drawn.bbox_obj, offset=(sil.x, sil.y)))
            layer_params.append({**layer.params, "obj_id": layer.obj_id, "annotated": kept,
                                 "dropped": layer.obj_id is not None and not kept, "blend": blend})
        shape = (H, W)
        sample = Sample(index, "composite", image, np.asarray(spec.camera.K, np.float64),
                        Placed(mask, ux, uy, shape).tightened(), Placed(depth, ux, uy, shape).tightened(), instances,
                        {"background": background_name, "redraws": redraws, "occlusion": comp.occlusion_mode,
                         "layers": layer_params})
        return add_keypoint_flags(sample, self.keypoints)


def too_hidden(layer: Layer, min_visib_fract: float) -> bool:
    """Whether an annotated layer shows too little of its object to be kept:
    less than ``min_visib_fract`` of its whole silhouette, or no pixel at all
    (an object whose silhouette is empty, e.g. wholly outside the image, is
    never kept, whatever ``min_visib_fract``)."""
    if layer.obj_id is None:
        return False
    visible = int(np.count_nonzero(layer.visible))
    return visible == 0 or visible < min_visib_fract * layer.px_count_all


def union_box(placed: list[Placed]) -> tuple[int, int, int, int]:
    """The box ``(x, y, w, h)`` that holds every crop of ``placed`` (a 0 x 0 one for none)."""
    if not placed:
        return 0, 0, 0, 0
    x0, y0 = min(p.x for p in placed), min(p.y for p in placed)
    x1, y1 = max(p.x + p.width for p in placed), max(p.y + p.height for p in placed)
    return x0, y0, x1 - x0, y1 - y0


def occlude_by_depth(layers: list[Layer]) -> list[Layer]:
    """Order ``layers`` far to near (by the median depth of their pixels) and set
    each one's ``visible`` pixels by a z-buffer: a pixel belongs to the layer
    whose surface there is nearest (ties to the later, nearer-ranked layer), as a
    camera sees the scene. Returns the layers in that order."""
    def median_depth(layer):
        d = layer.drawn.depth.crop[layer.silhouette.crop] if layer.drawn.depth is not None else np.zeros(0)
        return float(np.median(d)) if d.size else np.inf

    layers = sorted(layers, key=median_depth, reverse=True)  # stable: equal depths keep their drawn order
    # The z-buffer covers the layers' union only: the same owners, less memory to fill.
    ux, uy, uw, uh = union_box([layer.silhouette for layer in layers])
    zbuf = np.full((uh, uw), np.inf, np.float32)
    owner = np.full((uh, uw), -1, np.int32)
    windows = [np.s_[s.y - uy:s.y - uy + s.height, s.x - ux:s.x - ux + s.width]
               for s in (layer.silhouette for layer in layers)]
    for i, (layer, window) in enumerate(zip(layers, windows)):
        z = zbuf[window]
        nearer = layer.silhouette.crop & (layer.drawn.depth.crop <= z)
        z[nearer] = layer.drawn.depth.crop[nearer]
        owner[window][nearer] = i
    for i, (layer, window) in enumerate(zip(layers, windows)):
        layer.visible = layer.silhouette.crop & (owner[window] == i)
    return layers


def open_source(spec, models: list[ObjectModel]):
    """The source data set of cut instances, and its eligible (sample, instance)
    pairs: visible enough, of an object the spec knows with the same keypoints."""
    path = spec.resolve(Path(spec.composites.source))
    ds = open_dataset(path)
    by_id = {m.info.obj_id: m for m in models}
    for obj_id, info in ds.objects.items():
        m = by_id.get(obj_id)
        if m is not None and (len(info["keypoints_3d"]) != len(m.info.keypoints_3d)
                              or not np.allclose(info["keypoints_3d"], m.info.keypoints_3d, atol=1e-7)):
            raise DatasetError(path, f"object {obj_id}: its keypoints differ from those of the spec's mesh "
                                     f"{spec.objects[[o.id for o in spec.objects].index(obj_id)].mesh}; "
                                     "cut instances must come from the same model")
    eligible = []
    for sample_index, inst_index, obj_id, visib in ds.instance_index():
        if obj_id in by_id and visib >= spec.composites.source_min_visib_fract:
            eligible.append((sample_index, inst_index))
    if not eligible:
        raise DatasetError(path, f"has no instance of the spec's objects with visib_fract >= "
                                 f"{spec.composites.source_min_visib_fract} to cut")
    return ds, eligible


def composite_context(spec, renderer_factory) -> CompositeContext:
    """Worker-side context for the ``composites`` part."""
    return CompositeContext.create(spec, renderer_factory)


def composites_plan(spec) -> PartPlan | None:
    """The ``composites`` part of a spec: ``composites.count`` per object; None for none."""
    if spec.composites is None or spec.composites.count <= 0:
        return None
    comp = spec.composites
    meta = {"per_object": comp.count, "source": comp.source, "occlusion": comp.occlusion_mode}
    if comp.pool is not None:
        meta["pool"] = {"uses": comp.pool.uses, "block": comp.pool.block}
    # Fresh renders' masks are the renderer's own silhouettes; a pool's are resampled, cut ones warped.
    meta["exact_masks"] = comp.source == "render" and comp.pool is None
    return PartPlan("composites", "composite", comp.count * len(spec.objects), spec.output.shard_size,
                    composite_context, meta)
