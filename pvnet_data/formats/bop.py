"""The BOP format (LM, LM-O, YCB-V, T-LESS, ...), both ways: BOP data sets in
as ``kind: real`` data sets of ours, and ours out as BOP folders (millimetres,
``scene_gt_info.json`` and ``models_info.json`` written). Each part of an
exported data set becomes one BOP scene (numbered from 1 in part order) of the
chosen split.

Imported visible masks come from ``mask_visib/``; the whole silhouette
(``px_count_all``, ``bbox_obj``) from ``scene_gt_info.json`` when there is one,
else rendered from the mesh and pose. BOP's symmetries come along (in metres),
and an object with any is symmetric (ADD-S). Names and ``symmetric`` flags,
which BOP's files do not hold, travel in an export's :data:`OBJECTS_FILE`.
``--split auto`` (the import's default) takes the one split folder there is.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np

from pvnet_data.assets.models import model_from_dataset, model_ply_bytes, scale_symmetries, symmetries_in_metres
from pvnet_data.errors import DatasetError, PvnetDataError
from pvnet_data.formats.common import (SPLIT_AUTO, ImageWriter, ImportSettings, RealContext, auto_split, json_field,
                                       k_from_file, k_to_file, load_checked, read_color_image, read_image, read_json,
                                       split_hint, staged_output)
from pvnet_data.generation.annotations import instance_annotation
from pvnet_data.generation.tiles import render_object
from pvnet_data.geometry import bop_bbox
from pvnet_data.progress import progress_bar
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import write_json_atomic

__all__ = ["BOP_DEPTH_SCALE", "BOP_VISIB_DELTA_MM", "OBJECTS_FILE", "bop_splits", "bop_split", "bop_models",
           "bop_objects_side_file", "bop_items", "bop_rgb_suffixes", "BopContext", "distance_image", "bop_visible",
           "check_bop_exportable", "export_bop"]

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
            overlap += int(np.count_nonzero(visible & (mask != 0)))
            visible &= mask == 0  # a pixel two masks claim stays with the earlier instance (scene_gt order)
            mask[visible] = len(instances) + 1
            gi = info_all.get(key, [])[g] if info_all is not None and len(info_all.get(key, [])) > g else None
            if gi is not None:
                px_all = int(json_field(d / "scene_gt_info.json", gi, f"{key}[{g}]", "px_count_all"))
                box = [int(v) for v in json_field(d / "scene_gt_info.json", gi, f"{key}[{g}]", "bbox_obj")]
            else:
                sil = self.whole(obj_id, R, t, K)
                px_all, box = (sil.count, sil.bbox()) if sil is not None else (0, [-1, -1, -1, -1])
            px_all = max(px_all, int(visible.sum()))
            instances.append(instance_annotation(obj_id, R, t, K, self.models[obj_id].info.keypoints_3d, visible,
                                                 px_all, box))
        return self.sample(index, rgb, encoded, depth, mask, K, instances,
                           {"source": f"{self.split.name}/{scene}/{im:06d}", "mask_visib_overlap_px": overlap,
                            "unknown_objects": unknown})



# --- out --------------------------------------------------------------------------

#: BOP's visibility tolerance (mm): an object pixel is visible where its own
#: distance is at most the scene's plus this (``calc_gt_info.py``'s ``delta``).
BOP_VISIB_DELTA_MM = 15.0


def distance_image(depth_mm: np.ndarray, K: np.ndarray, x0: int = 0, y0: int = 0) -> np.ndarray:
    """Distance from the camera centre (mm) of each pixel's depth, as BOP's
    ``misc.depth_im_to_dist_im_fast`` computes it with the K it reads (pixel
    (u, v) at integer coordinates u, v of that K). ``depth_mm`` may be a window
    of the image with its top-left pixel at (x0, y0): each pixel's distance
    depends on its own depth and coordinates alone, so a window gives the very
    numbers of the whole image there."""
    H, W = depth_mm.shape
    X = (np.arange(x0, x0 + W) - K[0, 2]) / np.float64(K[0, 0])
    Y = (np.arange(y0, y0 + H) - K[1, 2]) / np.float64(K[1, 1])
    d = depth_mm.astype(np.float64)
    return np.sqrt((X[None, :] * d) ** 2 + (Y[:, None] * d) ** 2 + d ** 2)


def bop_visible(d_obj: np.ndarray, d_scene: np.ndarray, delta: float = BOP_VISIB_DELTA_MM) -> np.ndarray:
    """BOP's visible mask of an object (``visibility.estimate_visib_mask_gt``,
    mode bop19) from the distance images (:func:`distance_image`) of the object
    alone and of the scene: its pixels whose distance is at most the scene's +
    ``delta``, or where the scene has no depth."""
    diff = d_obj.astype(np.float32) - d_scene.astype(np.float32)
    return ((diff <= delta) | (d_scene == 0)) & (d_obj > 0)


def _models(ds, models: dict, folder: Path) -> dict:
    """Each model (``models``: obj_id -> the loaded ObjectModel) as BOP names it
    (``obj_{id:06d}.ply``, millimetres, normals and colours), and BOP's
    ``models_info.json``; returns the info."""
    info = {}
    folder.mkdir(parents=True, exist_ok=True)
    scale = 1000.0
    for obj_id, o in sorted(ds.objects.items()):
        (folder / f"obj_{obj_id:06d}.ply").write_bytes(model_ply_bytes(models[obj_id].mesh, "binary", scale))
        lo, size = np.asarray(o["bbox_min"]) * scale, np.asarray(o["bbox_size"]) * scale
        entry = {"diameter": o["diameter"] * scale, "min_x": lo[0], "min_y": lo[1], "min_z": lo[2],
                 "size_x": size[0], "size_y": size[1], "size_z": size[2]}
        entry.update(scale_symmetries(o.get("symmetries_discrete"), o.get("symmetries_continuous"), scale))
        info[str(obj_id)] = {k: float(v) if isinstance(v, (np.floating, float)) else v for k, v in entry.items()}
    write_json_atomic(folder / "models_info.json", info)
    return info


def _objects_file(ds) -> dict:
    """:data:`OBJECTS_FILE`: each object's name and ``symmetric`` flag, which
    BOP's files have no place for. Warned about: an object marked symmetric
    without symmetries (models_info.json lists none, so BOP's own tools take it
    for an asymmetric one), and one with symmetries not marked symmetric (BOP's
    readers take it for a symmetric one)."""
    objects = {}
    for obj_id, o in sorted(ds.objects.items()):
        symmetric, listed = bool(o.get("symmetric")), bool(o.get("symmetries_discrete") or
                                                            o.get("symmetries_continuous"))
        if listed and not symmetric:
            log.warning("object %d (%s) has symmetries but is not marked symmetric: BOP's readers, and pvnet-data "
                        "import bop, take an object with symmetries for a symmetric one (ADD-S)", obj_id, o["name"])
        if symmetric and not listed:
            log.warning("object %d (%s) is symmetric (ADD-S) but has no symmetries: BOP's models_info.json holds "
                        "symmetries, not the flag, so it lists none and bop_toolkit will evaluate the object as "
                        "asymmetric; %s keeps the flag for pvnet-data import bop (give the spec's "
                        "objects[].symmetries to export them)", obj_id, o["name"], OBJECTS_FILE)
        objects[str(obj_id)] = {"name": str(o["name"]), "symmetric": symmetric}
    return {"format": "pvnet-data/bop-objects", "format_version": 1, "objects": objects}


def check_bop_exportable(ds) -> None:
    """Refuse, before anything is written, a data set BOP cannot hold exactly:
    an instance whose K differs from its image's (cut-and-paste instances)."""
    for part, start, reader in ds.shards():
        table, Ks = reader.instance_table(), reader.intrinsics()
        bad = np.nonzero(~np.all(np.isclose(table["K"], Ks[table["sample"]]), axis=(1, 2)))[0]
        if len(bad):
            j = int(table["sample"][bad[0]])
            raise PvnetDataError(f"{ds.root / part}: sample {part}/{int(reader.indices()[j]):06d} has an instance "
                                 "with its own intrinsics (a cut-and-paste instance); BOP has one K per image, so "
                                 "this part cannot be exported exactly")


class _Scene:
    """The files of one BOP scene, gathered as its images are written."""

    def __init__(self, folder: Path):
        self.folder = folder
        for d in ("rgb", "depth", "mask", "mask_visib"):
            (folder / d).mkdir(parents=True, exist_ok=True)
        self.gt, self.camera, self.info = {}, {}, {}

    def close(self) -> None:
        write_json_atomic(self.folder / "scene_gt.json", self.gt)
        write_json_atomic(self.folder / "scene_camera.json", self.camera)
        write_json_atomic(self.folder / "scene_gt_info.json", self.info)


def _export_sample(scene: _Scene, s: dict, renderer, models: dict, convention: str, writer: ImageWriter) -> None:
    """One image: rgb, depth, per-instance masks by BOP's rules, and its entries.
    Each instance is rendered, and tested against the scene's depth, within its
    silhouette's box only: outside it BOP's visible mask is empty."""
    im, key = s["index"], str(s["index"])
    H, W = s["rgb"].shape[:2]
    K_file = k_to_file(s["K"], convention)
    writer.write(scene.folder / "rgb" / f"{im:06d}.png", s["rgb"][..., ::-1])
    scene.camera[key] = {"cam_K": K_file.ravel().tolist(), "depth_scale": BOP_DEPTH_SCALE}
    depth_mm = None
    if s["depth"] is not None:
        stored = np.clip(np.round(s["depth"] * 1000.0 / BOP_DEPTH_SCALE), 0, 65535).astype(np.uint16)
        writer.write(scene.folder / "depth" / f"{im:06d}.png", stored)
        depth_mm = stored.astype(np.float32) * BOP_DEPTH_SCALE  # what BOP's scripts will read
    scene.gt[key], scene.info[key] = [], []
    for g, inst in enumerate(s["instances"]):
        scene.gt[key].append({"obj_id": int(inst["obj_id"]), "cam_R_m2c": np.asarray(inst["R"]).ravel().tolist(),
                              "cam_t_m2c": (np.asarray(inst["t"]) * 1000.0).tolist()})
        whole = render_object(renderer, models[inst["obj_id"]], inst["R"], inst["t"], s["K"], W, H, None)
        box = whole.depth  # the silhouette's box inside the image
        obj_mm = box.crop * np.float32(1000.0)
        on = obj_mm > 0
        window = (slice(box.y, box.y + box.height), slice(box.x, box.x + box.width))
        silhouette = np.zeros((H, W), np.uint8)
        silhouette[window] = on * np.uint8(255)
        if depth_mm is not None:
            scene_mm = depth_mm[window]
            visible = np.zeros((H, W), bool)
            visible[window] = bop_visible(distance_image(obj_mm, K_file, box.x, box.y),
                                          distance_image(scene_mm, K_file, box.x, box.y))
            valid = int(np.count_nonzero(scene_mm[on] > 0))
        else:  # no depth to test against: our own visible mask
            visible, valid = s["mask"] == g + 1, 0
        px_visib = int(np.count_nonzero(visible))
        px_all = whole.px_count_all
        name = f"{im:06d}_{g:06d}.png"
        writer.write(scene.folder / "mask" / name, silhouette)
        writer.write(scene.folder / "mask_visib" / name, visible.astype(np.uint8) * 255)
        scene.info[key].append({
            "bbox_obj": [int(v) for v in whole.bbox_obj] if px_visib > 0 else [-1, -1, -1, -1],
            "bbox_visib": bop_bbox(visible), "px_count_all": int(px_all), "px_count_valid": valid,
            "px_count_visib": px_visib, "visib_fract": float(px_visib / px_all) if px_all > 0 else 0.0})


def _camera_json(K_file: np.ndarray, width: int, height: int) -> dict:
    return {"cx": float(K_file[0, 2]), "cy": float(K_file[1, 2]), "fx": float(K_file[0, 0]),
            "fy": float(K_file[1, 1]), "width": int(width), "height": int(height), "depth_scale": BOP_DEPTH_SCALE}


def _targets(scenes: dict[int, dict]) -> tuple[list, list]:
    """BOP 19 targets (per image and object, its instance count) and BOP 24
    targets (per image) of every exported image."""
    t19, t24 = [], []
    for scene_id, gt in scenes.items():
        for im in sorted(gt, key=int):
            counts: dict[int, int] = {}
            for inst in gt[im]:
                counts[inst["obj_id"]] = counts.get(inst["obj_id"], 0) + 1
            t19.extend({"im_id": int(im), "inst_count": n, "obj_id": oid, "scene_id": scene_id}
                       for oid, n in sorted(counts.items()))
            t24.append({"im_id": int(im), "scene_id": scene_id})
    return t19, t24


def export_bop(path, out, renderer_factory, split: str = "train", convention: str = "corner",
               overwrite: bool = False, progress: bool = True) -> Path:
    """Write the data set at ``path`` in the BOP format under ``out``, so that
    bop_toolkit's own scripts reproduce its annotations, with the objects'
    names and ``symmetric`` flags in :data:`OBJECTS_FILE` beside them.

    Args:
        path: a data set folder or part; each part becomes one scene (1, 2, ...).
        out: the BOP data set folder to write (written beside it, then renamed).
        renderer_factory: renders each instance's depth for ``mask/``, BOP's
            depth-based ``mask_visib/`` and ``scene_gt_info.json``.
        split: the split folder (``train``, ``test``, ...); test splits also get
            ``test_targets_bop19.json`` and ``test_targets_bop24.json``.
        convention: the pixel convention of the written K: ``corner`` (BOP's
            renderers and BlenderProc: principal point from the top-left pixel's
            corner, so ours + 0.5) or ``opencv`` (as ours).
        overwrite: replace an existing non-empty ``out``.
        progress: show progress bars.
    """
    ds = open_dataset(path)
    check_bop_exportable(ds)
    renderer = renderer_factory()
    try:
        models = {}
        for obj_id, o in ds.objects.items():
            models[obj_id] = model_from_dataset(o, o["model_path"])
            renderer.add_object(obj_id, models[obj_id].mesh)
        with staged_output(out, overwrite, (ds.root,), format="bop") as tmp, ImageWriter() as writer:
            _models(ds, models, tmp / "models")
            shutil.copytree(tmp / "models", tmp / "models_eval")  # BOP's evaluation reads the same models there
            write_json_atomic(tmp / OBJECTS_FILE, _objects_file(ds))
            gts, first = {}, None
            for scene_id, part in enumerate(ds.parts, 1):
                sub = open_dataset(ds.root / part)
                scene = _Scene(tmp / split / f"{scene_id:06d}")
                for i in progress_bar(range(len(sub)), desc=f"export {part}", disable=not progress, unit="img"):
                    s = sub[i]
                    _export_sample(scene, s, renderer, models, convention, writer)
                    if i == 0:
                        camera = _camera_json(k_to_file(s["K"], convention), s["rgb"].shape[1], s["rgb"].shape[0])
                        write_json_atomic(tmp / f"camera_{part}.json", camera)
                        first = first or camera
                scene.close()
                gts[scene_id] = scene.gt
            if first is not None:
                write_json_atomic(tmp / "camera.json", first)
            if split.startswith("test"):
                t19, t24 = _targets(gts)
                write_json_atomic(tmp / "test_targets_bop19.json", t19)
                write_json_atomic(tmp / "test_targets_bop24.json", t24)
    finally:
        renderer.close()
    return Path(out)
