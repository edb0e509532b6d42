"""COCO out, for the 2D detectors: ``export --format coco`` (one
``annotations.json`` and ``images/``, what pycocotools, Detectron2's
``load_coco_json`` and mmdet's ``CocoDataset`` take as it is), and each BOP
scene's ``scene_gt_coco.json``, as bop_toolkit's ``scripts/calc_gt_coco.py``
writes it from the BOP files (:class:`SceneCoco`).

The two differ where the tools do. ``scene_gt_coco.json`` is the script's,
field for field (its dates left out, so that an export stays reproducible):
every instance with visible pixels, ``ignore`` where ``visib_fract < 0.1``,
boxes from BOP's ``mask/`` and ``mask_visib/`` (inside the image), uncompressed
RLE. The detector file has no ``ignore`` (Detectron2 asserts it is 0, and
``COCOeval`` overwrites it): instances below ``min_visib`` are left out and
counted instead, and so are instances with no visible pixel; the amodal box is
the whole silhouette's, clipped to the image.

Boxes are COCO's ``[x, y, w, h]`` with pixel (u, v) covering [u, u + 1): a mask
from column x_min to x_max has ``w = x_max - x_min + 1`` (BOP's boxes, in our
shards, have no + 1).
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pvnet_data.errors import PvnetDataError
from pvnet_data.formats.common import staged_output
from pvnet_data.formats.polygons import mask_polygons
from pvnet_data.geometry import bop_bbox_extent, pixel_extent
from pvnet_data.progress import progress_bar
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import write_json_atomic

log = logging.getLogger(__name__)

__all__ = ["BBOX_TYPES", "SEGMENTATIONS", "BOP_IGNORE_BELOW", "rle_counts", "SceneCoco", "check_options",
           "categories", "Selection", "select_instances", "write_image", "coco_box", "export_coco"]

BBOX_TYPES = ("amodal", "modal")
SEGMENTATIONS = ("rle", "polygon")
#: ``calc_gt_coco.py`` marks an instance ``ignore`` below this visible fraction.
BOP_IGNORE_BELOW = 0.1


def rle_counts(mask: np.ndarray) -> dict:
    """Uncompressed COCO RLE of the true pixels of ``mask`` (H, W): run lengths
    in column-major order, starting with a run of false pixels (0 when the
    first pixel is true), as ``bop_toolkit_lib.pycoco_utils.binary_mask_to_rle``
    writes it."""
    flat = np.asarray(mask, bool).ravel(order="F")
    if flat.size == 0:
        return {"counts": [], "size": list(mask.shape)}
    edges = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    runs = np.diff(np.concatenate([[0], edges, [flat.size]]))
    counts = ([0] if flat[0] else []) + runs.tolist()
    return {"counts": counts, "size": [int(mask.shape[0]), int(mask.shape[1])]}


def _bop_dataset_name(root: Path) -> str:
    """The BOP data set's name (its folder's), also while the export is written
    in :func:`~pvnet_data.store.outputs.staged_output`'s ``.NAME.tmp-PID``."""
    m = re.fullmatch(r"\.(.+)\.tmp-\d+", root.name)
    return m.group(1) if m else root.name


class SceneCoco:
    """One BOP scene's ``scene_gt_coco.json`` and ``scene_gt_coco_modal.json``
    as ``calc_gt_coco.py`` (``--use_all_gt``; ``--bbox_type amodal`` and
    ``modal``) writes them from the scene's files, gathered image by image:
    :meth:`add_image`, then :meth:`add_instance` for each of its ``scene_gt``
    entries in order, with BOP's masks (``mask/``, ``mask_visib/``) and
    ``visib_fract``; :meth:`write` when the scene is done."""

    def __init__(self):
        self.images: list[dict] = []
        self.annotations: dict[str, list[dict]] = {"amodal": [], "modal": []}
        self._im_id = None

    def add(self, image, file_name: str) -> None:
        """A :class:`~pvnet_data.formats.bop_export.BopImage` as its files hold
        it: the colour file's name relative to the scene folder, its
        ``mask/`` and ``mask_visib/`` and its ``scene_gt_info`` entries."""
        H, W = image.rgb.shape[:2]
        self.add_image(image.im_id, file_name, W, H)
        for gt, whole, visible, info in zip(image.gt, image.masks, image.visible, image.info):
            self.add_instance(gt["obj_id"], visible, whole, info["visib_fract"])

    def add_image(self, im_id: int, file_name: str, width: int, height: int) -> None:
        self._im_id = int(im_id)
        self.images.append({"id": int(im_id), "file_name": file_name, "width": int(width), "height": int(height),
                            "license": 1, "coco_url": "", "flickr_url": ""})

    def add_instance(self, obj_id: int, visible: np.ndarray, whole: np.ndarray, visib_fract: float) -> None:
        """An instance of the last image: its object, its visible and whole
        masks (H, W) inside the image and its ``visib_fract``. Skipped, as
        the script skips it, when either mask is empty (the whole one only for
        amodal boxes)."""
        area = int(np.count_nonzero(visible))
        if area == 0:
            return
        rle = rle_counts(visible)
        for kind, mask in (("amodal", whole), ("modal", visible)):
            box = pixel_extent(np.asarray(mask) != 0)
            if box[2] <= 0:
                continue
            anns = self.annotations[kind]
            anns.append({"id": len(anns) + 1, "image_id": self._im_id, "category_id": int(obj_id), "iscrowd": 0,
                         "area": area, "bbox": box, "segmentation": rle,
                         "width": int(visible.shape[1]), "height": int(visible.shape[0]),
                         "ignore": bool(visib_fract < BOP_IGNORE_BELOW)})

    def write(self, folder: Path) -> None:
        """Write both files into the scene ``folder`` (``DATASET/SPLIT/SCENE``),
        the categories being every object of ``DATASET/models/models_info.json``
        (the script's ``dp_model["obj_ids"]``), named by their ids."""
        folder = Path(folder)
        root, split = folder.parent.parent, folder.parent.name
        name = _bop_dataset_name(root)
        info_file = root / "models" / "models_info.json"
        obj_ids = sorted(int(k) for k in json.loads(info_file.read_text())) if info_file.is_file() else []
        cats = [{"id": i, "name": str(i), "supercategory": name} for i in obj_ids]
        info = {"description": f"{name}_{split}", "url": "https://github.com/thodan/bop_toolkit",
                "version": "0.1.0", "contributor": ""}
        for kind, file in (("amodal", "scene_gt_coco.json"), ("modal", "scene_gt_coco_modal.json")):
            write_json_atomic(folder / file, {"info": info, "licenses": [], "categories": cats,
                                              "images": self.images, "annotations": self.annotations[kind]},
                              indent=None)


# --- the detectors' COCO --------------------------------------------------------


def check_options(fmt: str, bbox: str, min_visib: float, segmentation: str | None = None) -> None:
    """Refuse, before anything is read, an option value the export cannot take."""
    if bbox not in BBOX_TYPES:
        raise PvnetDataError(f"--bbox: expected one of {', '.join(BBOX_TYPES)}, got {bbox!r}")
    if segmentation is not None and segmentation not in SEGMENTATIONS:
        raise PvnetDataError(f"--segmentation: expected one of {', '.join(SEGMENTATIONS)}, got {segmentation!r}")
    if not (isinstance(min_visib, (int, float)) and 0.0 <= float(min_visib) <= 1.0):
        raise PvnetDataError(f"--min-visib: expected a visible fraction from 0 to 1, got {min_visib!r} "
                             f"(--format {fmt})")


def categories(ds, fmt: str) -> dict[int, str]:
    """Each object id to the name it is exported under, in ascending id order:
    its own name, with ``_<id>`` added where two objects share one (mmdet finds
    categories by name). COCO's category ids are the object ids, so an id below
    1 is refused (Detectron2 and mmdet count categories from 1)."""
    ids = sorted(ds.objects)
    if fmt == "coco" and ids and ids[0] < 1:
        raise PvnetDataError(f"{ds.root}: --format coco: object id {ids[0]} cannot be a COCO category_id, which "
                             "is the object id and counts from 1 (Detectron2 and mmdet take 0 for no object); "
                             "give the object an id of 1 or more")
    names = [str(ds.objects[i].get("name") or f"obj_{i:06d}") for i in ids]
    return {i: (n if names.count(n) == 1 else f"{n}_{i}") for i, n in zip(ids, names)}


@dataclass
class Selection:
    """Which instances an export writes, and what it left out."""

    min_visib: float
    written: int = 0
    below: int = 0  #: visible, but below min_visib
    empty: int = 0  #: no visible pixel (hidden or outside the image)
    images: int = 0
    without: int = 0  #: images listed with no instance written

    def summary(self) -> str:
        return (f"{self.images} images ({self.without} with no instance), {self.written} instances; left out: "
                f"{self.below} below --min-visib {self.min_visib:g}, {self.empty} with no visible pixel")


def select_instances(instances: list[dict], selection: Selection) -> list[int]:
    """The numbers of the instances of an image to write, counted in ``selection``."""
    keep = []
    for g, inst in enumerate(instances):
        if int(inst["px_count_visib"]) <= 0:
            selection.empty += 1
        elif float(inst["visib_fract"]) < selection.min_visib:
            selection.below += 1
        else:
            keep.append(g)
    selection.images += 1
    selection.written += len(keep)
    selection.without += not keep
    return keep


def write_image(ds, i: int, folder: Path, sample_id: str) -> str:
    """Sample ``i``'s colour image into ``folder`` as its stored bytes (no
    decoding, no loss), named ``{part}_{index:06d}.{jpg|png}``; returns the name."""
    data, fmt = ds.encoded_rgb(i)
    name = f"{sample_id.replace('/', '_')}.{'jpg' if fmt == 'jpg' else 'png'}"
    (folder / name).write_bytes(data)
    return name


def coco_box(inst: dict, visible: np.ndarray, bbox: str) -> list[int]:
    """The instance's COCO box: the visible pixels' (modal), or the whole
    silhouette's (amodal, from its BOP ``bbox_obj``), clipped to the image and
    grown to hold every visible pixel (an imported mask may reach past the
    rendered silhouette)."""
    vx, vy, vw, vh = pixel_extent(visible)
    if bbox == "modal" or int(inst["bbox_obj"][2]) < 0:
        return [vx, vy, vw, vh]
    x, y, w, h = bop_bbox_extent(inst["bbox_obj"])
    H, W = visible.shape
    x0, y0 = min(max(x, 0), vx), min(max(y, 0), vy)
    x1, y1 = max(min(x + w, W), vx + vw), max(min(y + h, H), vy + vh)
    return [x0, y0, x1 - x0, y1 - y0]


def _segmentation(visible: np.ndarray, kind: str):
    if kind == "polygon":
        return [p.ravel().tolist() for p in mask_polygons(visible)]
    from pycocotools import mask as coco_mask  # a dependency; imported here to keep the library light

    rle = coco_mask.encode(np.asfortranarray(visible.astype(np.uint8)))
    return {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}


def export_coco(path, out, bbox: str = "amodal", segmentation: str = "rle", min_visib: float = 0.1,
                overwrite: bool = False, progress: bool = True) -> Selection:
    """Write the data set at ``path`` as one COCO file for detectors.

    ``OUT/images/{part}_{index:06d}.{jpg|png}`` (the stored bytes) and
    ``OUT/annotations.json``: every image, listed even with no instance, each
    visible instance at or above ``min_visib`` with ``category_id`` its object
    id, ``iscrowd`` 0, ``area`` its visible pixels, ``bbox`` (``amodal``: the
    whole silhouette's, clipped to the image; ``modal``: the visible pixels'),
    ``segmentation`` of the visible mask (compressed RLE, or ``polygon``) and
    ``visib_fract``. No ``ignore`` field. Returns what was written and left out.
    """
    check_options("coco", bbox, min_visib, segmentation)
    ds = open_dataset(path)
    names = categories(ds, "coco")
    selection = Selection(float(min_visib))
    images, annotations = [], []
    ids = ds.sample_ids()
    with staged_output(out, overwrite, (ds.root,), format="coco") as tmp:
        (tmp / "images").mkdir()
        for i in progress_bar(range(len(ds)), desc="export coco", disable=not progress, unit="img"):
            name = write_image(ds, i, tmp / "images", ids[i])
            mask, instances = ds.read_mask(i)
            H, W = mask.shape
            images.append({"id": i + 1, "file_name": name, "width": int(W), "height": int(H)})
            full = mask.full()
            for g in select_instances(instances, selection):
                inst, visible = instances[g], full == g + 1
                annotations.append({
                    "id": len(annotations) + 1, "image_id": i + 1, "category_id": int(inst["obj_id"]),
                    "iscrowd": 0, "area": int(np.count_nonzero(visible)), "bbox": coco_box(inst, visible, bbox),
                    "segmentation": _segmentation(visible, segmentation),
                    "visib_fract": round(float(inst["visib_fract"]), 6)})
        cats = [{"id": i, "name": n, "supercategory": "object"} for i, n in names.items()]
        write_json_atomic(tmp / "annotations.json", {"info": {"description": f"pvnet-data export of {ds.root.name}"},
                                                     "licenses": [], "categories": cats, "images": images,
                                                     "annotations": annotations}, indent=None)
    log.debug("%s: exported as COCO: %s", ds.root, selection.summary())
    return selection
