"""``pvnet-data import``: real data in, as data sets in our format with
``kind: real``, usable everywhere (as Cut-and-Paste sources, by ``truncate``,
the trainer and the evaluator). The formats themselves are in
:mod:`pvnet_data.formats.bop` and :mod:`pvnet_data.formats.linemod`."""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import replace
from pathlib import Path

from pvnet_data.errors import DatasetError
from pvnet_data.formats.bop import OBJECTS_FILE, BopContext, bop_items, bop_models, bop_rgb_suffixes, bop_split
from pvnet_data.formats.bop_webdataset_import import (WDS_LAYOUT, WebdatasetContext, webdataset_items,
                                                      webdataset_models, webdataset_rgb_suffixes)
from pvnet_data.formats.common import SPLIT_AUTO, ImportSettings, read_json, resolve_image_format
from pvnet_data.formats.linemod import (LinemodContext, linemod_items, linemod_models, linemod_rgb_suffixes,
                                        linemod_split)
from pvnet_data.generation.jobs import Job, PartPlan, RunOptions, run_job
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import listing_digest

log = logging.getLogger(__name__)

__all__ = ["ImportSettings", "resolved_settings", "import_context", "import_job", "import_dataset", "import_warnings"]


def import_context(settings, renderer_factory):
    """Worker-side context of an import: the layout's own."""
    if settings.layout == WDS_LAYOUT:
        return WebdatasetContext(settings, renderer_factory)
    return BopContext(settings, renderer_factory) if settings.layout == "bop" else \
        LinemodContext(settings, renderer_factory)


def _layout(settings: ImportSettings):
    """The layout's ``(models, items, rgb suffixes, split)`` functions."""
    if settings.layout == WDS_LAYOUT:
        return webdataset_models, webdataset_items, webdataset_rgb_suffixes, lambda s: "train"
    if settings.layout == "bop":
        return bop_models, bop_items, bop_rgb_suffixes, bop_split
    return linemod_models, linemod_items, linemod_rgb_suffixes, linemod_split


def _source_digest(settings: ImportSettings, items) -> str:
    h = hashlib.sha256(json.dumps({k: v for k, v in settings.to_dict().items() if k != "source"},
                                  sort_keys=True).encode())
    h.update(repr(items).encode())
    root = Path(settings.source)
    files = sorted(root.rglob("*.json"))[:2000]
    if settings.layout == WDS_LAYOUT:  # the shards themselves, by name and size
        files += sorted(root.glob("shard-*.tar"))
    return listing_digest(h, root, files, end="").hexdigest()[:16]


def resolved_settings(settings: ImportSettings) -> ImportSettings:
    """``settings`` with ``split: auto`` resolved to the source's one split
    (:func:`pvnet_data.formats.bop.bop_split`,
    :func:`pvnet_data.formats.linemod.linemod_split`) and ``image_format:
    auto`` from the colour files' suffixes
    (:func:`pvnet_data.formats.common.resolve_image_format`), so that the
    workers, the resume key and the manifest see the split and the format the
    shards hold: an import under ``auto`` resumes one begun with the split or
    format it chose."""
    if not Path(settings.source).is_dir():
        raise DatasetError(settings.source, "no such folder")
    _, _, rgb_suffixes, split = _layout(settings)
    if settings.split == SPLIT_AUTO:
        settings = replace(settings, split=split(settings))
    if settings.image_format != "auto":
        return settings
    suffixes = rgb_suffixes(settings)
    return replace(settings, image_format=resolve_image_format("auto", suffixes))


def import_job(settings: ImportSettings) -> Job:
    """The job of ``pvnet-data import``: one part named after the split."""
    settings = resolved_settings(settings)  # refuses a missing source folder
    layout_models, layout_items, _, _ = _layout(settings)
    models, items = layout_models(settings), layout_items(settings)
    plan = PartPlan(settings.split, "real", len(items), settings.shard_size, import_context,
                    {"layout": settings.layout})
    return Job(root=Path(settings.out), digest=_source_digest(settings, items),
               name=f"{Path(settings.source).name}-{settings.split}",
               provenance={"source": {"path": str(settings.source), "layout": settings.layout,
                                      "split": settings.split, "name": Path(settings.source).name, "spec_hash": ""},
                           "import": settings.to_dict(), "spec": None},
               objects=[(m, {"num_keypoints": settings.keypoints, **extra}) for m, extra in models.values()],
               plans=[plan], image_format=settings.image_format, inputs=(Path(settings.source),))


def import_dataset(settings: ImportSettings, renderer_factory, workers: int = 1, progress: bool = True,
                   overwrite: bool = False) -> Path:
    """``pvnet-data import``: the data set at ``settings.source`` into ``settings.out``;
    what the layout had that could not be kept as it is (masks two instances
    claim, annotations of objects without a model) is warned about and counted."""
    settings = resolved_settings(settings)
    if settings.layout == "bop" and not (Path(settings.source) / OBJECTS_FILE).is_file():
        log.info(_plain_bop_note(settings))
    root = run_job(settings, (), lambda: import_job(settings), renderer_factory,
                   RunOptions(max(1, int(workers)), progress, overwrite))
    for line in import_warnings(open_dataset(root, verify=False)):
        log.warning(line)
    return root


def _plain_bop_note(settings: ImportSettings) -> str:
    """What an import of a BOP data set that pvnet-data did not write (no
    OBJECTS_FILE) takes for the names and ``symmetric`` flags BOP does not hold."""
    info = read_json(Path(settings.source) / "models" / "models_info.json")
    ids = [int(k) for k, e in info.items() if str(k).isdigit() and (not settings.objects or int(k) in settings.objects)
           and isinstance(e, dict) and (e.get("symmetries_discrete") or e.get("symmetries_continuous"))]
    return (f"{settings.source}: no {OBJECTS_FILE} (not a pvnet-data export): objects are named obj_XXXXXX, and "
            "symmetric (ADD-S) where models/models_info.json gives symmetries: "
            f"{', '.join(map(str, sorted(ids))) or 'none'}")


def import_warnings(ds) -> list[str]:
    """Warnings about an imported data set, from its samples' ``params``."""
    overlap_px = overlap_images = unknown = unknown_images = 0
    for _, _, reader in ds.shards():
        for p in reader.params():
            n = int(p.get("mask_visib_overlap_px", 0))
            overlap_px, overlap_images = overlap_px + n, overlap_images + (n > 0)
            u = int(p.get("unknown_objects", 0))
            unknown, unknown_images = unknown + u, unknown_images + (u > 0)
    out = []
    if overlap_images:
        out.append(f"{ds.root}: in {overlap_images} of {len(ds)} images, mask_visib masks of two instances overlap "
                   f"({overlap_px} pixels in all); each such pixel was given to the earlier instance in scene_gt "
                   "order (see docs/real-data.md)")
    if unknown_images:
        out.append(f"{ds.root}: {unknown} annotations in {unknown_images} images are of objects with no model in "
                   "models/ (or left out by --objects) and were dropped")
    return out


