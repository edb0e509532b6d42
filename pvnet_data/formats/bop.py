"""The BOP format (LM, LM-O, YCB-V, T-LESS, ...) in: BOP data sets as
``kind: real`` data sets of ours (the way out is :mod:`pvnet_data.formats.bop_export`).

Imported visible masks come from ``mask_visib/``; the whole silhouette
(``px_count_all``, ``bbox_obj``) from ``scene_gt_info.json`` when there is one,
else rendered from the mesh and pose. BOP's symmetries come along (in metres),
and an object with any is symmetric (ADD-S). Names and ``symmetric`` flags,
which BOP's files do not hold, travel in an export's :data:`OBJECTS_FILE`.
``--split auto`` (the import's default) takes the one split folder there is.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from pvnet_data.assets.models import symmetries_in_metres
from pvnet_data.errors import DatasetError
from pvnet_data.formats.common import (SPLIT_AUTO, ImportSettings, RealContext, auto_split, json_field, k_from_file,
                                       load_checked, read_color_image, read_image, read_json, split_hint)

__all__ = ["BOP_DEPTH_SCALE", "OBJECTS_FILE", "bop_splits", "bop_split", "bop_models", "bop_objects_side_file",
           "bop_items", "bop_rgb_suffixes", "BopContext"]

log = logging.getLogger(__name__)

#: Depth PNG units of the exported BOP depth images: value x 0.1 = millimetres
#: (uint16 covers 6.5 m); larger depths are clipped, never wrapped.
BOP_DEPTH_SCALE = 0.1
#: What BOP's files have no place for, kept by an export beside them: each
#: object's name and ``symmetric`` flag (``{"objects": {"1": {"name": "duck",
#: "symmetric": false}}}``); ``import bop`` reads it when it is there.
OBJECTS_FILE = "pvnet_data_objects.json"


# --- in ---------------------------------------------------------------------------

def bop_splits(root: Path) -> list[str]:
    """The split folders of a BOP data set: those holding a scene
    (``NNNNNN/scene_gt.json``), such as ``train``, ``test`` or ``train_pbr``."""
    return sorted(p.name for p in Path(root).iterdir() if p.is_dir() and any(
        s.is_dir() and s.name.isdigit() and (s / "scene_gt.json").is_file() for s in p.iterdir()))


def bop_split(settings: ImportSettings) -> str:
    """The split folder to import: ``--split`` as given (see :func:`_bop_split_dir`),
    or for ``auto`` the data set's only split folder."""
    return _split(Path(settings.source), settings.split)


def _split(root: Path, split: str) -> str:
    if split != SPLIT_AUTO:
        return split
    return auto_split(root, "BOP data set", bop_splits(root),
                      "split folder of scenes (such as train/000001/scene_gt.json)")


def _bop_split_dir(root: Path, split: str) -> Path:
    """``split``'s folder: ``split/``, else the one ``split_*/`` (``test`` is
    ``test_primesense/`` in T-LESS); refused, naming the split folders there,
    when there is none or several."""
    split = _split(root, split)
    if (root / split).is_dir():
        return root / split
    found = bop_splits(root)
    candidates = [s for s in found if s.startswith(split + "_")]
    if len(candidates) == 1:
        return root / candidates[0]
    if candidates:
        raise DatasetError(root, f"no {split}/ folder, and {len(candidates)} {split}_*/ folders: "
                                 f"{split_hint(candidates)}")
    what = f"this BOP data set has: {split_hint(found)}" if found else \
        "nor any other split folder of scenes (NNNNNN/scene_gt.json): expected a BOP data set folder"
    raise DatasetError(root, f"no {split}/ (or {split}_*/) folder of scenes; {what}")


def bop_objects_side_file(root: Path) -> dict[int, dict]:
    """What a pvnet-data export keeps of its objects beside BOP's files
    (:data:`OBJECTS_FILE`): obj_id -> ``{"name", "symmetric"}``; empty for
    other BOP data sets."""
    path = Path(root) / OBJECTS_FILE
    if not path.is_file():
        return {}
    table = json_field(path, read_json(path), "(top level)", "objects")
    out = {}
    for key, entry in (table.items() if isinstance(table, dict) else ()):
        name, symmetric = json_field(path, entry, key, "name"), json_field(path, entry, key, "symmetric")
        if not key.isdigit() or not isinstance(name, str) or not name or not isinstance(symmetric, bool):
            raise DatasetError(path, f"entry {key}: expected an object id with a name (text) and symmetric "
                                     "(true or false)")
        out[int(key)] = {"name": name, "symmetric": symmetric}
    return out


def bop_models(settings: ImportSettings) -> dict:
    """obj_id -> (the model, its symmetries in metres) of the objects to import.
    An object is symmetric (ADD-S) when models_info.json gives it a symmetry,
    or a pvnet-data export's :data:`OBJECTS_FILE` says so; names come from that
    file too, else they are ``obj_XXXXXX``."""
    root = Path(settings.source)
    mdir = root / "models"
    info = read_json(mdir / "models_info.json")
    side = bop_objects_side_file(root)
    models = {}
    for key, entry in sorted(info.items(), key=lambda kv: int(kv[0])):
        obj_id = int(key)
        if settings.objects and obj_id not in settings.objects:
            continue
        disc, cont = entry.get("symmetries_discrete") or [], entry.get("symmetries_continuous") or []
        ours = side.get(obj_id, {"name": f"obj_{obj_id:06d}", "symmetric": False})
        model = load_checked(mdir / f"obj_{obj_id:06d}.ply", "mm", obj_id, ours["name"], settings.keypoints,
                             ours["symmetric"] or bool(disc or cont))
        models[obj_id] = (model, symmetries_in_metres(disc, cont, "mm") if disc or cont else {})
    if not models:
        raise DatasetError(mdir / "models_info.json", f"no object of {list(settings.objects)} here")
    return models


def bop_rgb_suffixes(settings: ImportSettings) -> set[str]:
    """The file suffixes in the colour folders (``rgb/`` or ``gray/``) of the scenes to import."""
    split = _bop_split_dir(Path(settings.source), settings.split)
    out = set()
    for d in sorted(p for p in split.iterdir() if p.is_dir() and p.name.isdigit()):
        if settings.scenes and int(d.name) not in settings.scenes:
            continue
        folder = d / ("rgb" if (d / "rgb").is_dir() else "gray")
        out |= {p.suffix for p in folder.iterdir()} if folder.is_dir() else set()
    return out


def bop_items(settings: ImportSettings) -> list[tuple[str, int]]:
    split = _bop_split_dir(Path(settings.source), settings.split)
    items = []
    for scene in sorted(p for p in split.iterdir() if p.is_dir() and p.name.isdigit()):
        if settings.scenes and int(scene.name) not in settings.scenes:
            continue
        gt = read_json(scene / "scene_gt.json")
        items.extend((scene.name, int(im)) for im in sorted(gt, key=int))
    if not items:
        raise DatasetError(split, "no scenes with scene_gt.json to import")
    return items


class BopContext(RealContext):
    def __init__(self, settings: ImportSettings, renderer_factory):
        self.settings = settings
        self.split = _bop_split_dir(Path(settings.source), settings.split)
        self.models = {k: m for k, (m, _) in bop_models(settings).items()}
        self.items = bop_items(settings)
        self._scenes: dict = {}
        self._factory = renderer_factory

    def _scene(self, name):
        if name not in self._scenes:
            d = self.split / name
            info = d / "scene_gt_info.json"
            self._scenes[name] = (read_json(d / "scene_gt.json"), read_json(d / "scene_camera.json"),
                                  read_json(info) if info.exists() else None)
        return self._scenes[name]

    def _image_path(self, d: Path, sub: str, im: int) -> Path:
        for ext in (".png", ".jpg", ".tif"):
            p = d / sub / f"{im:06d}{ext}"
            if p.exists():
                return p
        return d / sub / f"{im:06d}.png"

    def make_sample(self, index: int):
        scene, im = self.items[index]
        d = self.split / scene
        gt_all, cam_all, info_all = self._scene(scene)
        key = str(im)
        cam = cam_all.get(key)
        if cam is None:
            raise DatasetError(d / "scene_camera.json", f"entry {key}: missing (scene_gt.json has it)")
        K = k_from_file(json_field(d / "scene_camera.json", cam, key, "cam_K", (3, 3)), self.settings.pixel_convention)
        rgb_dir = "rgb" if (d / "rgb").is_dir() else "gray"
        rgb, encoded = read_color_image(self._image_path(d, rgb_dir, im), self.settings.image_format)
        H, W = rgb.shape[:2]
        depth = None
        dpath = self._image_path(d, "depth", im)
        if dpath.exists():
            raw = read_image(dpath, color=False)
            depth = raw.astype(np.float32) * float(cam.get("depth_scale", 1.0)) / 1000.0
        mask = np.zeros((H, W), np.uint16)
        instances, overlap, unknown = [], 0, 0
        for g, gt in enumerate(gt_all[key]):
            obj_id = int(json_field(d / "scene_gt.json", gt, f"{key}[{g}]", "obj_id"))
            if obj_id not in self.models:
                unknown += 1
                continue
            R = json_field(d / "scene_gt.json", gt, f"{key}[{g}]", "cam_R_m2c", (3, 3))
            t = json_field(d / "scene_gt.json", gt, f"{key}[{g}]", "cam_t_m2c", (3,)) / 1000.0
            mpath = d / "mask_visib" / f"{im:06d}_{g:06d}.png"
            visible = read_image(mpath, color=False) > 0
            if visible.shape != (H, W):
                raise DatasetError(mpath, f"mask is {visible.shape[1]}x{visible.shape[0]}, the image {W}x{H}")
            gi = info_all.get(key, [])[g] if info_all is not None and len(info_all.get(key, [])) > g else None
            whole = None if gi is None else (
                int(json_field(d / "scene_gt_info.json", gi, f"{key}[{g}]", "px_count_all")),
                json_field(d / "scene_gt_info.json", gi, f"{key}[{g}]", "bbox_obj"))
            overlap += self.add_instance(mask, instances, obj_id, R, t, K, visible, whole)
        params = {"source": f"{self.split.name}/{scene}/{im:06d}", "mask_visib_overlap_px": overlap,
                  "unknown_objects": unknown}
        if "cam_R_w2c" in cam or "cam_t_w2c" in cam:  # the camera in the scene's frame (BOP's mm; ours in metres)
            params["cam_R_w2c"] = json_field(d / "scene_camera.json", cam, key, "cam_R_w2c", (3, 3)).tolist()
            params["cam_t_w2c"] = (json_field(d / "scene_camera.json", cam, key, "cam_t_w2c", (3,)) / 1000.0).tolist()
        return self.sample(index, rgb, encoded, depth, mask, K, instances, params)
