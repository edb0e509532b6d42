"""The BOP format out: our data sets as BOP folders (millimetres,
``scene_gt_info.json`` and ``models_info.json`` written), which bop_toolkit's
own scripts read back to the same annotations. Each part of an exported data
set becomes one BOP scene of the chosen split (numbered from 1 in part order),
except a ``scenes`` part, each of whose physically placed scenes becomes one
BOP scene, its images' camera poses in that scene's frame (``cam_R_w2c``,
``cam_t_w2c``). The way in is :mod:`pvnet_data.formats.bop`.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np

from pvnet_data.assets.models import model_from_dataset, model_ply_bytes, scale_symmetries
from pvnet_data.errors import PvnetDataError
from pvnet_data.formats.bop import BOP_DEPTH_SCALE, OBJECTS_FILE
from pvnet_data.formats.common import ImageWriter, k_to_file, staged_output
from pvnet_data.generation.tiles import render_object
from pvnet_data.geometry import bop_bbox
from pvnet_data.progress import progress_bar
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import write_json_atomic

log = logging.getLogger(__name__)

__all__ = ["BOP_VISIB_DELTA_MM", "distance_image", "bop_visible", "check_bop_exportable", "export_bop"]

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
    if "cam_R_w2c" in s["params"]:  # a physically placed scene's view: the camera in the scene's frame, in mm
        scene.camera[key].update(cam_R_w2c=np.asarray(s["params"]["cam_R_w2c"]).ravel().tolist(),
                                 cam_t_w2c=(np.asarray(s["params"]["cam_t_w2c"]) * 1000.0).tolist())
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
        path: a data set folder or part; each part becomes one scene (1, 2, ...),
            each placed scene of a ``scenes`` part one scene.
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
            for part in ds.parts:
                sub = open_dataset(ds.root / part)
                physical = ds.manifest.parts[part].kind == "scene"  # each placed scene its own BOP scene
                scenes: dict = {}
                for i in progress_bar(range(len(sub)), desc=f"export {part}", disable=not progress, unit="img"):
                    s = sub[i]
                    where = s["params"]["scene"] if physical else None
                    if where not in scenes:
                        scene_id = len(gts) + len(scenes) + 1
                        scenes[where] = (scene_id, _Scene(tmp / split / f"{scene_id:06d}"))
                    _export_sample(scenes[where][1], s, renderer, models, convention, writer)
                    if i == 0:
                        camera = _camera_json(k_to_file(s["K"], convention), s["rgb"].shape[1], s["rgb"].shape[0])
                        write_json_atomic(tmp / f"camera_{part}.json", camera)
                        first = first or camera
                if not scenes:  # an empty part is still a scene, as before
                    scene_id = len(gts) + 1
                    scenes[None] = (scene_id, _Scene(tmp / split / f"{scene_id:06d}"))
                for scene_id, scene in scenes.values():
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
