"""Truncation LINEMOD (PVNet, Sec. 5): crops in which only a fraction of an
object's area stays in the image.

For each source sample and instance, the object's *whole* silhouette is
rendered from its mesh and pose (not read from the clipped or occluded mask),
a target fraction is drawn uniformly from the range, and a crop window is
chosen at random among the integer positions whose share of the silhouette is
within ``TOLERANCE`` of the target (found exactly with a summed-area table over
every position). Samples that cannot reach the range are skipped and counted,
never kept. The window does not scale the image, so the intrinsics are only
shifted; outside the source image it is zero-padded. The target instance is
the crop's first instance; the other instances of the source that show in the
crop are annotated after it (with their own whole silhouettes), so that no
object in a crop goes unlabelled. A window in which no pixel of the target is
visible (where the part of it in the window is hidden or lies beyond the source
image) is skipped too: every target shows.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pvnet_data.assets.models import model_from_dataset
from pvnet_data.generation.annotations import add_keypoint_flags, instance_annotation, model_keypoints
from pvnet_data.generation.jobs import Job, PartPlan, RunOptions, run_job
from pvnet_data.generation.sampling import sample_rng
from pvnet_data.generation.tiles import whole_silhouette
from pvnet_data.geometry import shift_K
from pvnet_data.placed import Placed, overlap
from pvnet_data.spec import canonical_json
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import shards_digest
from pvnet_data.store.sample import Sample

__all__ = ["TOLERANCE", "TruncateSettings", "in_window_fractions", "choose_window", "TruncateContext",
           "truncate_job", "truncate_dataset"]

#: How close to the drawn target a window's in-window fraction must be.
TOLERANCE = 0.005


@dataclass(frozen=True)
class TruncateSettings:
    """What ``pvnet-data truncate`` was asked for (picklable: workers get it)."""

    source: Path
    out: Path
    visible: tuple[float, float] = (0.4, 0.6)
    size: tuple[int, int] | None = (256, 256)  # (width, height); None: the source's size
    seed: int = 0
    shard_size: int = 256
    image_format: str = "jpg"
    jpeg_quality: int = 95

    def to_dict(self) -> dict:
        return {"source": str(self.source), "visible": list(self.visible),
                "size": list(self.size) if self.size else None, "seed": self.seed, "shard_size": self.shard_size,
                "image_format": self.image_format, "jpeg_quality": self.jpeg_quality}


def in_window_fractions(silhouette: np.ndarray, ox: int, oy: int, width: int, height: int):
    """The share of ``silhouette`` (a tile whose top-left pixel is at (ox, oy))
    inside a ``width`` x ``height`` window, for every top-left position (X, Y)
    where the window meets it: returns ``(fractions (ny, nx), X0, Y0)`` with
    ``fractions[j, i]`` for the window at (X0 + i, Y0 + j)."""
    th, tw = silhouette.shape
    total = int(np.count_nonzero(silhouette))
    # A summed-area table in int32 (exact: a tile holds far fewer than 2**31 pixels), built in place.
    sat = np.zeros((th + 1, tw + 1), np.int32)
    np.cumsum(silhouette, axis=0, dtype=np.int32, out=sat[1:, 1:])
    np.cumsum(sat[1:, 1:], axis=1, out=sat[1:, 1:])
    # Window [X, X + width) in tile coordinates [X - ox, X - ox + width), clipped to [0, tw].
    xs = np.arange(-width + 1, tw)  # tile-relative left edges that overlap
    ys = np.arange(-height + 1, th)
    x0, x1 = np.clip(xs, 0, tw), np.clip(xs + width, 0, tw)
    y0, y1 = np.clip(ys, 0, th), np.clip(ys + height, 0, th)
    rows = sat[y1] - sat[y0]  # (ny, tw + 1): the window's rows, summed down each column prefix
    counts = rows[:, x1] - rows[:, x0]
    return counts / max(total, 1), int(ox + xs[0]), int(oy + ys[0])


def choose_window(rng, silhouette, ox, oy, width, height, visible_range):
    """A window (X, Y) whose in-window fraction is near a target drawn uniformly
    from ``visible_range``; None when no position reaches the range."""
    frac, X0, Y0 = in_window_fractions(silhouette, ox, oy, width, height)
    lo, hi = visible_range
    target = float(rng.uniform(lo, hi))
    close = np.argwhere(np.abs(frac - target) <= TOLERANCE)
    if len(close) == 0:
        inside = (frac >= lo) & (frac <= hi)
        if not inside.any():
            return None
        err = np.where(inside, np.abs(frac - target), np.inf)
        close = np.argwhere(err == err.min())
    j, i = close[int(rng.integers(len(close)))]
    return X0 + int(i), Y0 + int(j), float(frac[j, i]), target


class TruncateContext:
    """What a worker holds to make truncated samples."""

    def __init__(self, settings: TruncateSettings, renderer_factory):
        self.settings = settings
        # The main process has checked every shard (source_pairs reads them all) and the job's digest holds their
        # checksums: a worker need not hash them again.
        self.source = open_dataset(settings.source, verify=False)
        self.models = source_models(self.source)
        self.keypoints = model_keypoints(self.models.values())
        self.pairs = source_pairs(self.source)
        self.exact_masks = exact_mask_parts(self.source)
        self.renderer = renderer_factory()
        for m in self.models.values():
            self.renderer.add_object(m.info.obj_id, m.mesh)
        self._last = None  # (sample index, sample): a composite's instances are consecutive pairs

    def _sample(self, si: int) -> dict:
        if self._last is None or self._last[0] != si:
            self._last = (si, self.source.read_placed(si, bgr=True))
        return self._last[1]

    def silhouette(self, s: dict, j: int) -> Placed | None:
        """Instance ``j``'s whole silhouette: its stored mask where that is the
        whole of it (all of it visible, in a part whose masks our renderer drew:
        the very pixels a depth-only render gives), else a depth-only render."""
        inst = s["instances"][j]
        if self.exact_masks.get(s["id"].split("/")[0]) and 0 < inst["px_count_visib"] == inst["px_count_all"]:
            mask = s["mask"]
            mine = Placed.tight(mask.crop == j + 1)  # placed in the mask's box
            return Placed(mine.crop, mask.x + mine.x, mask.y + mine.y)
        return whole_silhouette(self.renderer, self.models[inst["obj_id"]], inst["R"], inst["t"], inst["K"])

    def make_sample(self, index: int) -> Sample | None:
        st = self.settings
        si, ii = self.pairs[index]
        rng = sample_rng(st.seed, "truncated", index)
        s = self._sample(si)
        H, W = s["rgb"].shape[:2]
        w, h = st.size if st.size else (W, H)
        target_sil = self.silhouette(s, ii)
        if target_sil is None or target_sil.count == 0:
            return None
        chosen = choose_window(rng, target_sil.crop, target_sil.x, target_sil.y, w, h, st.visible)
        if chosen is None:
            return None
        X, Y, in_window, target = chosen
        rgb = np.zeros((h, w, 3), np.uint8)
        src_mask = np.zeros((h, w), np.uint16)
        depth = np.zeros((h, w), np.float32) if s["depth"] is not None else None
        hit = overlap(X, Y, w, h, W, H)  # the window's pixels that the source image has
        if hit is not None:
            dst, src = hit
            rgb[dst] = s["rgb"][src][..., ::-1]  # read in BGR order: swapped on the window only
        s["mask"].draw_into(src_mask, X, Y)
        if not np.any(src_mask == ii + 1):
            # The window holds its share of the whole silhouette, but none of the target shows there
            # (hidden by another instance, or beyond the source image): no label to learn; skipped.
            return None
        if depth is not None:
            s["depth"].draw_into(depth, X, Y)
        order = [ii] + [j for j in range(len(s["instances"])) if j != ii and np.any(src_mask == j + 1)]
        mask = np.zeros((h, w), np.uint16)
        instances = []
        for j in order:
            other = s["instances"][j]
            sil = target_sil if j == ii else self.silhouette(s, j)
            if sil is None:
                continue
            visible = src_mask == j + 1
            mask[visible] = len(instances) + 1
            instances.append(instance_annotation(
                other["obj_id"], other["R"], other["t"], shift_K(other["K"], X, Y),
                self.models[other["obj_id"]].info.keypoints_3d, visible, sil.count, sil.bbox(X, Y)))
        sample = Sample(index, "truncated", rgb, shift_K(s["K"], X, Y), Placed.tight(mask),
                        Placed.tight(depth) if depth is not None else None, instances,
                        {"source": s["id"], "instance": ii, "target_instance": 0, "window_xywh": [X, Y, w, h],
                         "in_window_fract": in_window, "target_fract": target})
        return add_keypoint_flags(sample, self.keypoints)


def exact_mask_parts(ds) -> dict[str, bool]:
    """Per part of ``ds``: whether its masks were drawn by our renderer from the
    meshes, so that a wholly visible instance's mask is its whole silhouette
    exactly, as its plan recorded (``exact_masks``). Data sets made before
    plans recorded it: renders, and composites of freshly rendered instances,
    are exact; imported and cut instances' masks are not (another renderer,
    annotators, a warp), nor are those of composites from an instance pool
    (resampled by the camera's turn)."""
    out = {}
    for name, entry in ds.manifest.parts.items():
        meta = entry.meta or {}
        if "exact_masks" in meta:
            out[name] = bool(meta["exact_masks"])
            continue
        fresh = entry.kind == "composite" and meta.get("source") == "render" and not meta.get("pool")
        out[name] = entry.kind == "render" or fresh
    return out


def source_models(ds) -> dict:
    return {obj_id: model_from_dataset(info, info["model_path"]) for obj_id, info in ds.objects.items()}


def source_pairs(ds) -> list[tuple[int, int]]:
    """Every (sample, instance) of the source, in order: output sample k is pair k."""
    return [(sample, inst) for sample, inst, _, _ in ds.instance_index()]


def truncate_context(settings, renderer_factory):
    return TruncateContext(settings, renderer_factory)


def truncate_job(settings: TruncateSettings) -> Job:
    """The job of ``pvnet-data truncate``: one ``truncated`` part, a sample per
    source instance (those that cannot reach the range are skipped)."""
    src = open_dataset(settings.source)
    pairs = source_pairs(src)
    decisive = {k: v for k, v in settings.to_dict().items() if k != "source"}  # where it lies decides nothing
    digest = shards_digest(hashlib.sha256(canonical_json(decisive).encode()), src.manifest, src.parts)
    plan = PartPlan("truncated", "truncated", len(pairs), settings.shard_size, truncate_context,
                    {"visible": list(settings.visible), "size": list(settings.size) if settings.size else None,
                     "exact_masks": False},
                    exact_counts=False)
    models = source_models(src)
    provenance = {"source": {"path": str(settings.source), "name": src.manifest.name,
                             "spec_hash": src.manifest.spec_hash, "parts": src.parts},
                  "truncation": settings.to_dict(), "spec": src.manifest.spec}
    objects = [(m, {"num_keypoints": len(m.info.keypoints_3d) - 1}) for m in models.values()]
    return Job(root=Path(settings.out), digest=digest.hexdigest()[:16], name=f"{src.manifest.name}-truncated",
               provenance=provenance, objects=objects, plans=[plan], image_format=settings.image_format,
               jpeg_quality=settings.jpeg_quality, inputs=(src.root,))


def truncate_dataset(settings: TruncateSettings, renderer_factory, workers: int = 1, progress: bool = True,
                     overwrite: bool = False) -> Path:
    """``pvnet-data truncate``: a truncated data set from any data set in our format."""
    return run_job(settings, (("truncated", truncate_context),), lambda: truncate_job(settings), renderer_factory,
                   RunOptions(max(1, int(workers)), progress, overwrite))
