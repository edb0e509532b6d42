"""The BOP format (LM, LM-O, YCB-V, T-LESS, ...), both ways: BOP data sets in
as ``kind: real`` data sets of ours, and ours out as BOP folders (millimetres,
``scene_gt_info.json`` and ``models_info.json`` written). Each part of an
exported data set becomes one BOP scene (numbered from 1 in part order) of the
chosen split.

Imported visible masks come from ``mask_visib/``; the whole silhouette
(``px_count_all``, ``bbox_obj``) from ``scene_gt_info.json`` when there is one,
else rendered from the mesh and pose. BOP's symmetries come along (in metres).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import trimesh
from tqdm import tqdm

from pvnet_data.assets.models import UNIT_SCALE, load_mesh, scale_symmetries
from pvnet_data.errors import DatasetError, PvnetDataError
from pvnet_data.formats.common import ImportSettings, RealContext, json_field, load_checked, read_image, read_json
from pvnet_data.generation.annotations import instance_annotation
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import write_json_atomic

__all__ = ["BOP_DEPTH_SCALE", "bop_models", "bop_items", "BopContext", "export_bop"]

#: Depth PNG units of the exported BOP depth images: value x 0.1 = millimetres
#: (uint16 covers 6.5 m); larger depths are clipped, never wrapped.
BOP_DEPTH_SCALE = 0.1



# --- in ---------------------------------------------------------------------------

def _bop_split_dir(root: Path, split: str) -> Path:
    candidates = sorted(p for p in root.iterdir() if p.is_dir() and (p.name == split or p.name.startswith(split + "_")))
    if not candidates:
        raise DatasetError(root, f"no {split}/ (or {split}_*/) folder of scenes here: expected a BOP data set folder")
    return candidates[0]


def bop_models(settings: ImportSettings) -> dict:
    root = Path(settings.source)
    mdir = root / "models"
    info = read_json(mdir / "models_info.json")
    models = {}
    for key, entry in sorted(info.items(), key=lambda kv: int(kv[0])):
        obj_id = int(key)
        if settings.objects and obj_id not in settings.objects:
            continue
        disc, cont = entry.get("symmetries_discrete", []), entry.get("symmetries_continuous", [])
        model = load_checked(mdir / f"obj_{obj_id:06d}.ply", "mm", obj_id, f"obj_{obj_id:06d}", settings.keypoints,
                             bool(disc or cont))
        extra = {}
        if disc or cont:
            scaled = scale_symmetries(disc, cont, UNIT_SCALE["mm"])
            extra = {"symmetries_discrete": scaled.get("symmetries_discrete", []),
                     "symmetries_continuous": scaled.get("symmetries_continuous", [])}
        models[obj_id] = (model, extra)
    if not models:
        raise DatasetError(mdir / "models_info.json", f"no object of {list(settings.objects)} here")
    return models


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

    def make_sample(self, index: int) -> dict:
        scene, im = self.items[index]
        d = self.split / scene
        gt_all, cam_all, info_all = self._scene(scene)
        key = str(im)
        cam = cam_all.get(key)
        if cam is None:
            raise DatasetError(d / "scene_camera.json", f"entry {key}: missing (scene_gt.json has it)")
        K = json_field(d / "scene_camera.json", cam, key, "cam_K", (3, 3))
        rgb_dir = "rgb" if (d / "rgb").is_dir() else "gray"
        rgb = read_image(self._image_path(d, rgb_dir, im), color=True)
        H, W = rgb.shape[:2]
        depth = None
        dpath = self._image_path(d, "depth", im)
        if dpath.exists():
            raw = read_image(dpath, color=False)
            depth = raw.astype(np.float32) * float(cam.get("depth_scale", 1.0)) / 1000.0
        mask = np.zeros((H, W), np.uint16)
        instances = []
        for g, gt in enumerate(gt_all[key]):
            obj_id = int(json_field(d / "scene_gt.json", gt, f"{key}[{g}]", "obj_id"))
            if obj_id not in self.models:
                continue
            R = json_field(d / "scene_gt.json", gt, f"{key}[{g}]", "cam_R_m2c", (3, 3))
            t = json_field(d / "scene_gt.json", gt, f"{key}[{g}]", "cam_t_m2c", (3,)) / 1000.0
            mpath = d / "mask_visib" / f"{im:06d}_{g:06d}.png"
            visible = read_image(mpath, color=False) > 0
            if visible.shape != (H, W):
                raise DatasetError(mpath, f"mask is {visible.shape[1]}x{visible.shape[0]}, the image {W}x{H}")
            visible &= mask == 0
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
        return {"index": index, "kind": "real", "rgb": rgb, "depth": depth, "mask": mask, "K": K,
                "instances": instances, "params": {"source": f"{self.split.name}/{scene}/{im:06d}"}}



# --- out --------------------------------------------------------------------------

def _models(ds, out_models: Path) -> dict:
    """Write each model as BOP names it (``obj_{id:06d}.ply``), in millimetres, and
    return BOP's models_info."""
    info = {}
    out_models.mkdir(parents=True, exist_ok=True)
    for obj_id, o in sorted(ds.objects.items()):
        mesh = load_mesh(o["model_path"], "m")
        scale = 1000.0
        v = np.asarray(mesh.vertices) * scale
        name = f"obj_{obj_id:06d}.ply"
        (out_models / name).write_bytes(trimesh.exchange.ply.export_ply(
            trimesh.Trimesh(v, mesh.faces, process=False), encoding="binary"))
        lo, size = np.asarray(o["bbox_min"]) * scale, np.asarray(o["bbox_size"]) * scale
        entry = {"diameter": o["diameter"] * scale, "min_x": lo[0], "min_y": lo[1], "min_z": lo[2],
                 "size_x": size[0], "size_y": size[1], "size_z": size[2]}
        entry.update(scale_symmetries(o.get("symmetries_discrete"), o.get("symmetries_continuous"), scale))
        info[str(obj_id)] = {k: float(v) if isinstance(v, (np.floating, float)) else v for k, v in entry.items()}
    return info


def export_bop(path, out, split: str = "train", progress: bool = True) -> Path:
    """Write the data set at ``path`` in the BOP format under ``out``."""
    ds = open_dataset(path)
    out = Path(out)
    write_json_atomic(out / "models" / "models_info.json", _models(ds, out / "models"))
    first_K = None
    for scene_id, part in enumerate(ds.parts, 1):
        sub = open_dataset(ds.root / part)
        scene = out / split / f"{scene_id:06d}"
        for d in ("rgb", "depth", "mask_visib"):
            (scene / d).mkdir(parents=True, exist_ok=True)
        gt, cam, info = {}, {}, {}
        for i in tqdm(range(len(sub)), desc=f"export {part}", disable=not progress, unit="img"):
            s = sub[i]
            im = s["index"]
            ext = ".png"
            cv2.imwrite(str(scene / "rgb" / f"{im:06d}{ext}"), s["rgb"][..., ::-1])
            cam[str(im)] = {"cam_K": np.asarray(s["K"]).ravel().tolist(), "depth_scale": BOP_DEPTH_SCALE}
            first_K = first_K if first_K is not None else s["K"]
            if s["depth"] is not None:
                d = np.clip(np.round(s["depth"] * 1000.0 / BOP_DEPTH_SCALE), 0, 65535).astype(np.uint16)
                cv2.imwrite(str(scene / "depth" / f"{im:06d}.png"), d)
            gt[str(im)], info[str(im)] = [], []
            for g, inst in enumerate(s["instances"]):
                if not np.allclose(inst["K"], s["K"]):
                    raise PvnetDataError(f"{ds.root / part}: sample {s['id']} instance {g} has its own intrinsics "
                                         "(a cut-and-paste instance); BOP has one K per image, so this part cannot "
                                         "be exported exactly")
                gt[str(im)].append({"obj_id": int(inst["obj_id"]), "cam_R_m2c": np.asarray(inst["R"]).ravel().tolist(),
                                    "cam_t_m2c": (np.asarray(inst["t"]) * 1000.0).tolist()})
                visible = s["mask"] == g + 1
                cv2.imwrite(str(scene / "mask_visib" / f"{im:06d}_{g:06d}.png"), visible.astype(np.uint8) * 255)
                valid = int(np.count_nonzero(visible & (s["depth"] > 0))) if s["depth"] is not None else 0
                info[str(im)].append({"bbox_obj": [int(v) for v in inst["bbox_obj"]],
                                      "bbox_visib": [int(v) for v in inst["bbox_visib"]],
                                      "px_count_all": int(inst["px_count_all"]), "px_count_valid": valid,
                                      "px_count_visib": int(inst["px_count_visib"]),
                                      "visib_fract": float(inst["visib_fract"])})
        write_json_atomic(scene / "scene_gt.json", gt)
        write_json_atomic(scene / "scene_camera.json", cam)
        write_json_atomic(scene / "scene_gt_info.json", info)
    if first_K is not None:
        H, W = sub[0]["rgb"].shape[:2]
        write_json_atomic(out / "camera.json", {"cx": first_K[0, 2], "cy": first_K[1, 2], "fx": first_K[0, 0],
                                          "fy": first_K[1, 1], "width": W, "height": H, "depth_scale": BOP_DEPTH_SCALE})
    return out


