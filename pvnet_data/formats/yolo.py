"""YOLO out, for Ultralytics: ``export --format yolo``.

``OUT/images/{part}_{index:06d}.{jpg|png}`` (the stored bytes),
``OUT/labels/{part}_{index:06d}.txt`` (one line per instance, an empty file
for an image with none) and ``OUT/data.yaml``. Class ``i`` is the ``i``-th
object id in ascending order (``data.yaml`` lists each class's name and object
id). Coordinates are normalised by each image's own width and height, so
parts of different image sizes share one export (Ultralytics letterboxes
every image to its ``imgsz``); K is not carried, so composites with their own
K per instance are exported as they are.

``--task detect``: ``class cx cy w h``, the COCO box of :func:`~pvnet_data.
formats.coco.coco_box` (amodal boxes clipped to the image). ``--task
segment``: ``class x1 y1 x2 y2 ...``, the visible mask's outline as one
polygon (:func:`~pvnet_data.formats.polygons.single_polygon`: pieces and holes
joined by cuts, as Ultralytics' own COCO converter joins them). Instances are
chosen as for COCO (:func:`~pvnet_data.formats.coco.select_instances`).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pvnet_data.errors import PvnetDataError
from pvnet_data.formats.coco import Selection, categories, check_options, coco_box, select_instances, write_image
from pvnet_data.formats.common import staged_output
from pvnet_data.formats.polygons import mask_polygons, single_polygon
from pvnet_data.progress import progress_bar
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import write_text_atomic

log = logging.getLogger(__name__)

__all__ = ["YOLO_TASKS", "YoloSelection", "export_yolo"]

YOLO_TASKS = ("detect", "segment")


@dataclass
class YoloSelection(Selection):
    """:class:`~pvnet_data.formats.coco.Selection`, and the small pieces of
    visible masks that a single polygon left out (``--task segment``)."""

    pieces_dropped: int = 0

    def summary(self) -> str:
        text = super().summary()
        return text + (f"; {self.pieces_dropped} small mask pieces left out of their polygons (each smaller than "
                       "the cut that would join it)" if self.pieces_dropped else "")


def _numbers(values) -> str:
    return " ".join(f"{min(max(float(v), 0.0), 1.0):.6f}" for v in values)


def _label(cls: int, inst: dict, visible: np.ndarray, task: str, bbox: str, selection: YoloSelection) -> str:
    H, W = visible.shape
    if task == "detect":
        x, y, w, h = coco_box(inst, visible, bbox)
        return f"{cls} {_numbers(((x + w / 2) / W, (y + h / 2) / H, w / W, h / H))}"
    polygon, dropped = single_polygon(mask_polygons(visible))
    selection.pieces_dropped += dropped
    return f"{cls} {_numbers((polygon / np.array([W, H], np.float64)).ravel())}"


def _data_yaml(names: dict[int, str]) -> str:
    """Ultralytics' ``data.yaml``, its strings written as JSON's (valid YAML)."""
    lines = ["# Ultralytics data set (pvnet-data export --format yolo). No `path`: Ultralytics takes this file's",
             "# folder. val is the same images as train: point it at another export to validate on other data.",
             "train: images", "val: images", f"nc: {len(names)}", "names:"]
    lines += [f"  {k}: {json.dumps(name, ensure_ascii=False)}" for k, name in enumerate(names.values())]
    lines += ["obj_ids: [" + ", ".join(str(i) for i in names) + "]  # the object id of each class"]
    return "\n".join(lines) + "\n"


def export_yolo(path, out, task: str = "detect", bbox: str = "amodal", min_visib: float = 0.1,
                overwrite: bool = False, progress: bool = True) -> YoloSelection:
    """Write the data set at ``path`` in Ultralytics' YOLO layout (module
    docstring); returns what was written and left out."""
    if task not in YOLO_TASKS:
        raise PvnetDataError(f"--task: expected one of {', '.join(YOLO_TASKS)}, got {task!r}")
    check_options("yolo", bbox, min_visib)
    ds = open_dataset(path)
    names = categories(ds, "yolo")
    cls_of = {obj_id: k for k, obj_id in enumerate(names)}
    selection = YoloSelection(float(min_visib))
    ids = ds.sample_ids()
    with staged_output(out, overwrite, (ds.root,), format="yolo", task=task) as tmp:
        (tmp / "images").mkdir()
        (tmp / "labels").mkdir()
        for i in progress_bar(range(len(ds)), desc="export yolo", disable=not progress, unit="img"):
            name = write_image(ds, i, tmp / "images", ids[i])
            mask, instances = ds.read_mask(i)
            full = mask.full()
            lines = [_label(cls_of[int(instances[g]["obj_id"])], instances[g], full == g + 1, task, bbox, selection)
                     for g in select_instances(instances, selection)]
            (tmp / "labels" / f"{Path(name).stem}.txt").write_text("".join(line + "\n" for line in lines))
        write_text_atomic(tmp / "data.yaml", _data_yaml(names))
    log.debug("%s: exported as YOLO (%s): %s", ds.root, task, selection.summary())
    return selection
