"""The BOP format out: our data sets as BOP folders (millimetres,
``scene_gt_info.json`` and ``models_info.json`` written), which bop_toolkit's
own scripts read back to the same annotations. Each part of an exported data
set becomes one BOP scene of the chosen split (numbered from 1 in part order),
except a ``scenes`` part, each of whose physically placed scenes becomes one
BOP scene, its images' camera poses in that scene's frame (``cam_R_w2c``,
``cam_t_w2c``). The way in is :mod:`pvnet_data.formats.bop`.

An image's record (:class:`BopImage`: its files' contents, in memory) is made
by :func:`bop_image` alone; this module writes it as BOP's scene folders
(:class:`_Scene`), :mod:`pvnet_data.formats.bop_webdataset` as BOP-webdataset
tar shards.
"""

from __future__ import annotations

import logging
import pickle
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pvnet_data.assets.models import model_from_dataset, model_ply_bytes, scale_symmetries
from pvnet_data.errors import PvnetDataError
from pvnet_data.formats.bop import BOP_DEPTH_SCALE, OBJECTS_FILE
from pvnet_data.formats.coco import SceneCoco
from pvnet_data.formats.common import ImageWriter, k_to_file, staged_output
from pvnet_data.generation.tiles import render_object
from pvnet_data.geometry import bop_bbox, object_coordinates
from pvnet_data.progress import progress_bar
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import write_json_atomic

log = logging.getLogger(__name__)

__all__ = ["BOP_VISIB_DELTA_MM", "FPS_COUNTS", "BopImage", "distance_image", "bop_visible", "check_bop_exportable",
           "bop_image", "bop_image_plan", "xyz_crop", "fps_points", "export_bop"]

#: BOP's visibility tolerance (mm): an object pixel is visible where its own
#: distance is at most the scene's plus this (``calc_gt_info.py``'s ``delta``).
BOP_VISIB_DELTA_MM = 15.0
#: The ``fps{N}_and_center`` keypoint sets of GDRNPP's ``models/fps_points.pkl``.
FPS_COUNTS = (4, 8, 12, 16, 20, 32, 64, 128, 256)
#: BOP's ids are written with six digits (``obj_000001.ply``, ``000001_000002.png``).
BOP_MAX_ID = 999999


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


def fps_points(models: dict) -> dict:
    """GDRNPP's ``models/fps_points.pkl``: per object (``str(obj_id)``), every
    ``fps{N}_and_center`` of :data:`FPS_COUNTS`, (N + 1, 3) float32 metres, the
    centre last: our own surface FPS (:func:`pvnet_data.keypoints.surface_keypoints`,
    from the model's bounding-box centre)."""
    from pvnet_data.keypoints import surface_keypoints

    out = {}
    for obj_id, m in sorted(models.items()):
        center = np.asarray(m.info.center_3d, np.float64)
        out[str(obj_id)] = {f"fps{n}_and_center": surface_keypoints(m.mesh.vertices, m.mesh.faces, center, n)
                            .astype(np.float32) for n in FPS_COUNTS}
    return out


def write_models(ds, models: dict, folder: Path, xyz: bool = False) -> None:
    """``models/`` (with ``fps_points.pkl`` for ``xyz``), ``models_eval/`` and
    :data:`OBJECTS_FILE` of a BOP export into ``folder``."""
    _models(ds, models, folder / "models")
    if xyz:
        (folder / "models" / "fps_points.pkl").write_bytes(pickle.dumps(fps_points(models), protocol=4))
    shutil.copytree(folder / "models", folder / "models_eval")  # BOP's evaluation reads the same models there
    write_json_atomic(folder / OBJECTS_FILE, _objects_file(ds))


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


def check_bop_exportable(ds, xyz: bool = False, option: str = "--xyz") -> None:
    """Refuse, before anything is written, a data set BOP cannot hold exactly:
    an instance whose K differs from its image's (cut-and-paste instances), an
    object id or image number beyond BOP's six digits, and, for ``xyz``
    (``option``), an object without its stored model to render it alone."""
    for obj_id, o in sorted(ds.objects.items()):
        if not 1 <= obj_id <= BOP_MAX_ID:
            raise PvnetDataError(f"{ds.root}: object id {obj_id} cannot be written in BOP's format, whose ids are "
                                 f"1 to {BOP_MAX_ID} (obj_{{id:06d}}.ply)")
        if xyz and not Path(o.get("model_path", "")).is_file():
            raise PvnetDataError(f"{ds.root}: {option} needs each object's model to render it alone, and object "
                                 f"{obj_id} has none at {o.get('model_path', '(no model_file)')}")
    for part, start, reader in ds.shards():
        table, Ks = reader.instance_table(), reader.intrinsics()
        bad = np.nonzero(~np.all(np.isclose(table["K"], Ks[table["sample"]]), axis=(1, 2)))[0]
        if len(bad):
            j = int(table["sample"][bad[0]])
            raise PvnetDataError(f"{ds.root / part}: sample {part}/{int(reader.indices()[j]):06d} has an instance "
                                 "with its own intrinsics (a cut-and-paste instance); BOP has one K per image, so "
                                 "this part cannot be exported exactly")
        if len(reader.indices()) and int(reader.indices().max()) > BOP_MAX_ID:
            raise PvnetDataError(f"{ds.root / part}: sample numbers beyond {BOP_MAX_ID} cannot be BOP image ids "
                                 "(six digits)")


def bop_image_plan(ds) -> list[tuple[str, int, int, int]]:
    """Every image of ``ds`` as the export numbers it, without decoding one:
    ``(part, sample in the part, scene_id, im_id)``. Each part is a scene,
    numbered from 1 in part order, except a ``scenes`` part, each of whose
    placed scenes is one, in the order of their first image."""
    plan, scene_count = [], 0
    for part in ds.parts:
        physical = ds.manifest.parts[part].kind == "scene"
        sub = open_dataset(ds.root / part)
        scenes: dict = {}
        i = 0
        for _, _, reader in sub.shards():
            params = reader.params() if physical else [None] * len(reader)
            for index, p in zip(reader.indices(), params):
                where = p["scene"] if physical else None
                if where not in scenes:
                    scenes[where] = scene_count + len(scenes) + 1
                plan.append((part, i, scenes[where], int(index)))
                i += 1
        scene_count += max(1, len(scenes))  # an empty part is still a scene, as before
    return plan


@dataclass
class BopImage:
    """One exported image, in memory: what BOP's scene files and
    BOP-webdataset's members hold of it. Masks are full frames (bool); ``xyz``
    (when asked) is per instance GDRNPP's ``{"xyz_crop", "xyxy"}``."""

    scene_id: int
    im_id: int
    rgb: np.ndarray  #: (H, W, 3) uint8, RGB
    depth: np.ndarray | None  #: (H, W) uint16 as written: value x depth_scale = mm
    camera: dict  #: its scene_camera entry
    gt: list = field(default_factory=list)  #: its scene_gt entries
    info: list = field(default_factory=list)  #: its scene_gt_info entries
    masks: list = field(default_factory=list)  #: per instance, the whole silhouette (mask/)
    visible: list = field(default_factory=list)  #: per instance, BOP's visible mask (mask_visib/)
    xyz: list | None = None

    @property
    def key(self) -> str:
        return f"{self.scene_id:06d}_{self.im_id:06d}"


def xyz_crop(depth, K, R, t, width: int, height: int) -> dict:
    """GDRNPP's object-coordinate record of an instance from its whole-object
    depth (a :class:`~pvnet_data.placed.Placed` inside the image, metres):
    ``{"xyz_crop": float16 (y2-y1+1, x2-x1+1, 3) metres, "xyxy": [x1, y1, x2, y2]}``
    over the inclusive box of its pixels; zeros over the full frame when none
    is in the image, as GDRNPP's generator writes it."""
    on = depth.crop > 0
    if not on.any():
        return {"xyz_crop": np.zeros((height, width, 3), np.float16), "xyxy": [0, 0, width - 1, height - 1]}
    rows, cols = np.nonzero(on.any(axis=1))[0], np.nonzero(on.any(axis=0))[0]
    y1, y2, x1, x2 = int(rows[0]), int(rows[-1]), int(cols[0]), int(cols[-1])
    crop = depth.crop[y1:y2 + 1, x1:x2 + 1]
    xyz = object_coordinates(crop, K, R, t, depth.x + x1, depth.y + y1)
    return {"xyz_crop": xyz.astype(np.float16), "xyxy": [depth.x + x1, depth.y + y1, depth.x + x2, depth.y + y2]}


def _instance(image: BopImage, g: int, inst: dict, s: dict, whole, depth_mm, K_file) -> None:
    """Instance ``g`` of sample ``s`` into ``image``: its gt entry, whole and
    visible masks and gt_info entry from its whole render ``whole`` (the one
    place each instance's visible mask is made), tested against the scene's
    depth within its silhouette's box only: outside it BOP's visible mask is
    empty."""
    H, W = image.rgb.shape[:2]
    image.gt.append({"obj_id": int(inst["obj_id"]), "cam_R_m2c": np.asarray(inst["R"]).ravel().tolist(),
                     "cam_t_m2c": (np.asarray(inst["t"]) * 1000.0).tolist()})
    box = whole.depth  # the silhouette's box inside the image
    obj_mm = box.crop * np.float32(1000.0)
    on = obj_mm > 0
    window = (slice(box.y, box.y + box.height), slice(box.x, box.x + box.width))
    silhouette = np.zeros((H, W), bool)
    silhouette[window] = on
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
    image.masks.append(silhouette)
    image.visible.append(visible)
    image.info.append({
        "bbox_obj": [int(v) for v in whole.bbox_obj] if px_visib > 0 else [-1, -1, -1, -1],
        "bbox_visib": bop_bbox(visible), "px_count_all": int(px_all), "px_count_valid": valid,
        "px_count_visib": px_visib, "visib_fract": float(px_visib / px_all) if px_all > 0 else 0.0})


def bop_image(s: dict, scene_id: int, renderer, models: dict, convention: str, xyz: bool = False) -> BopImage:
    """Sample ``s`` (a reader's dict) as image ``s["index"]`` of BOP scene
    ``scene_id``: depth, camera, per-instance masks by BOP's rules, entries and,
    for ``xyz``, each instance's object coordinates, all from one render of
    each instance alone (:func:`pvnet_data.generation.tiles.render_object`)."""
    H, W = s["rgb"].shape[:2]
    K_file = k_to_file(s["K"], convention)
    camera = {"cam_K": K_file.ravel().tolist(), "depth_scale": BOP_DEPTH_SCALE}
    scene_camera = s["scene_camera"]  # a physically placed scene's view: the camera in the scene's frame, in mm
    if scene_camera is not None:
        camera.update(cam_R_w2c=np.asarray(scene_camera.R_cam_from_world).ravel().tolist(),
                      cam_t_w2c=(np.asarray(scene_camera.t_cam_from_world) * 1000.0).tolist())
    depth_mm = stored = None
    if s["depth"] is not None:
        stored = np.clip(np.round(s["depth"] * 1000.0 / BOP_DEPTH_SCALE), 0, 65535).astype(np.uint16)
        depth_mm = stored.astype(np.float32) * BOP_DEPTH_SCALE  # what BOP's scripts will read
    image = BopImage(scene_id, int(s["index"]), s["rgb"], stored, camera, xyz=[] if xyz else None)
    for g, inst in enumerate(s["instances"]):
        whole = render_object(renderer, models[inst["obj_id"]], inst["R"], inst["t"], s["K"], W, H, None)
        _instance(image, g, inst, s, whole, depth_mm, K_file)
        if xyz:
            image.xyz.append(xyz_crop(whole.depth, s["K"], inst["R"], inst["t"], W, H))
    return image


class _Scene:
    """The files of one BOP scene, gathered as its images are written."""

    def __init__(self, folder: Path, xyz_folder: Path | None = None):
        self.folder = folder
        for d in ("rgb", "depth", "mask", "mask_visib"):
            (folder / d).mkdir(parents=True, exist_ok=True)
        self.xyz_folder = xyz_folder
        if xyz_folder is not None:
            xyz_folder.mkdir(parents=True, exist_ok=True)
        self.gt, self.camera, self.info = {}, {}, {}
        self.coco = SceneCoco()  # scene_gt_coco.json, as bop_toolkit's calc_gt_coco.py makes it

    def add(self, image: BopImage, writer: ImageWriter) -> None:
        """Write ``image``'s files and keep its entries."""
        im, key = image.im_id, str(image.im_id)
        writer.write(self.folder / "rgb" / f"{im:06d}.png", image.rgb[..., ::-1])
        if image.depth is not None:
            writer.write(self.folder / "depth" / f"{im:06d}.png", image.depth)
        for g, (whole, visible) in enumerate(zip(image.masks, image.visible)):
            name = f"{im:06d}_{g:06d}.png"
            writer.write(self.folder / "mask" / name, whole.astype(np.uint8) * np.uint8(255))
            writer.write(self.folder / "mask_visib" / name, visible.astype(np.uint8) * np.uint8(255))
        for g, record in enumerate(image.xyz or ()):
            (self.xyz_folder / f"{im:06d}_{g:06d}-xyz.pkl").write_bytes(pickle.dumps(record, protocol=4))
        self.camera[key], self.gt[key], self.info[key] = image.camera, image.gt, image.info
        self.coco.add(image, f"rgb/{im:06d}.png")

    def close(self) -> None:
        write_json_atomic(self.folder / "scene_gt.json", self.gt)
        write_json_atomic(self.folder / "scene_camera.json", self.camera)
        write_json_atomic(self.folder / "scene_gt_info.json", self.info)
        self.coco.write(self.folder)


def camera_json(K_file: np.ndarray, width: int, height: int) -> dict:
    """BOP's data-set-wide ``camera.json`` of an image of ``K_file``."""
    return {"cx": float(K_file[0, 2]), "cy": float(K_file[1, 2]), "fx": float(K_file[0, 0]),
            "fy": float(K_file[1, 1]), "width": int(width), "height": int(height), "depth_scale": BOP_DEPTH_SCALE}


def targets(scenes: dict[int, dict]) -> tuple[list, list]:
    """BOP 19 targets (per image and object, its instance count) and BOP 24
    targets (per image) of every exported image (``scenes``: scene_id ->
    its scene_gt)."""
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


def load_models(ds, renderer=None) -> dict:
    """obj_id -> each object's stored model, added to ``renderer`` when given."""
    models = {}
    for obj_id, o in ds.objects.items():
        models[obj_id] = model_from_dataset(o, o["model_path"])
        if renderer is not None:
            renderer.add_object(obj_id, models[obj_id].mesh)
    return models


def _write_images(ds, tmp: Path, split: str, renderer, models, convention, xyz, writer, progress) -> dict:
    """Every image of ``ds`` into its scene folder under ``tmp``, with the
    data-set-wide and per-part cameras; returns each scene's scene_gt."""
    plan = bop_image_plan(ds)
    scenes: dict[int, _Scene] = {}
    first = None
    for part in ds.parts:
        sub = open_dataset(ds.root / part)
        rows = [row for row in plan if row[0] == part]
        for part_, i, scene_id, _ in progress_bar(rows, desc=f"export {part}", disable=not progress, unit="img"):
            s = sub[i]
            if scene_id not in scenes:
                scenes[scene_id] = _Scene(tmp / split / f"{scene_id:06d}",
                                          tmp / split / "xyz_crop" / f"{scene_id:06d}" if xyz else None)
            scenes[scene_id].add(bop_image(s, scene_id, renderer, models, convention, xyz), writer)
            if i == 0:
                camera = camera_json(k_to_file(s["K"], convention), s["rgb"].shape[1], s["rgb"].shape[0])
                write_json_atomic(tmp / f"camera_{part}.json", camera)
                first = first or camera
        if not rows:  # an empty part is still a scene, as before
            scene_id = len(scenes) + 1
            scenes[scene_id] = _Scene(tmp / split / f"{scene_id:06d}")
    if first is not None:
        write_json_atomic(tmp / "camera.json", first)
    gts = {}
    for scene_id, scene in scenes.items():
        scene.close()
        gts[scene_id] = scene.gt
    return gts


def export_bop(path, out, renderer_factory, split: str = "train", convention: str = "corner",
               overwrite: bool = False, progress: bool = True, xyz: bool = False) -> Path:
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
        xyz: also write GDRNPP's object coordinates, ``split/xyz_crop/{scene}/
            {im}_{gt}-xyz.pkl`` (:func:`xyz_crop`), and ``models/fps_points.pkl``
            (:func:`fps_points`), from the same renders of each instance alone.
    """
    ds = open_dataset(path)
    check_bop_exportable(ds, xyz)
    renderer = renderer_factory()
    try:
        models = load_models(ds, renderer)
        with staged_output(out, overwrite, (ds.root,), format="bop") as tmp, ImageWriter() as writer:
            write_models(ds, models, tmp, xyz)
            gts = _write_images(ds, tmp, split, renderer, models, convention, xyz, writer, progress)
            if split.startswith("test"):
                t19, t24 = targets(gts)
                write_json_atomic(tmp / "test_targets_bop19.json", t19)
                write_json_atomic(tmp / "test_targets_bop24.json", t24)
    finally:
        renderer.close()
    return Path(out)
