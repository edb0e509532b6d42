"""Our data sets out, for other trainers: the BOP format and clean-pvnet's custom
layout, with units converted (millimetres for BOP), ``scene_gt_info.json`` and
``models_info.json`` written. Each part of the data set becomes one BOP scene
(numbered from 1 in part order) of the chosen split."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from pvnet_data.store.dataset import open_dataset
from pvnet_data.errors import DatasetError, PvnetDataError

#: Depth PNG units of the exported BOP depth images: value x 0.1 = millimetres
#: (uint16 covers 6.5 m); larger depths are clipped, never wrapped.
BOP_DEPTH_SCALE = 0.1


def _write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def _models(ds, out_models: Path) -> dict:
    """Write each model as BOP names it (``obj_{id:06d}.ply``), in millimetres, and
    return BOP's models_info."""
    import trimesh

    from pvnet_data.assets.models import load_mesh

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
        disc = o.get("symmetries_discrete") or []
        cont = o.get("symmetries_continuous") or []
        if disc:
            mats = []
            for m in disc:
                T = np.asarray(m, np.float64).reshape(4, 4).copy()
                T[:3, 3] *= scale
                mats.append(T.ravel().tolist())
            entry["symmetries_discrete"] = mats
        if cont:
            entry["symmetries_continuous"] = [{"axis": c["axis"], "offset": [x * scale for x in c["offset"]]}
                                              for c in cont]
        info[str(obj_id)] = {k: float(v) if isinstance(v, (np.floating, float)) else v for k, v in entry.items()}
    return info


def _write_model(info: dict, path: Path) -> None:
    import shutil

    shutil.copyfile(info["model_path"], path)  # our models/ copies are metres already


def export_bop(path, out, split: str = "train", progress: bool = True) -> Path:
    """Write the data set at ``path`` in the BOP format under ``out``."""
    import cv2
    from tqdm import tqdm

    ds = open_dataset(path)
    out = Path(out)
    _write_json(out / "models" / "models_info.json", _models(ds, out / "models"))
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
        _write_json(scene / "scene_gt.json", gt)
        _write_json(scene / "scene_camera.json", cam)
        _write_json(scene / "scene_gt_info.json", info)
    if first_K is not None:
        H, W = sub[0]["rgb"].shape[:2]
        _write_json(out / "camera.json", {"cx": first_K[0, 2], "cy": first_K[1, 2], "fx": first_K[0, 0],
                                          "fy": first_K[1, 1], "width": W, "height": H, "depth_scale": BOP_DEPTH_SCALE})
    return out


def export_clean_pvnet(path, out, obj_id: int | None = None, progress: bool = True) -> Path:
    """Write one object's samples of the data set at ``path`` in clean-pvnet's custom
    layout: ``rgb/{i}.jpg``, ``mask/{i}.png`` (0/255), ``pose/pose{i}.npy`` (3x4,
    metres), ``model.ply`` (metres), ``camera.txt``, ``diameter.txt``. clean-pvnet
    has one K for the whole folder: samples whose K differs from the first are
    refused with an error naming them."""
    import cv2
    from tqdm import tqdm

    ds = open_dataset(path)
    if obj_id is None:
        obj_id = min(ds.objects)
    if obj_id not in ds.objects:
        raise DatasetError(ds.root, f"--object: no object {obj_id}; it has {sorted(ds.objects)}")
    out = Path(out)
    for d in ("rgb", "mask", "pose"):
        (out / d).mkdir(parents=True, exist_ok=True)
    _write_model(ds.objects[obj_id], out / "model.ply")
    K0, n = None, 0
    for i in tqdm(range(len(ds)), desc="export clean-pvnet", disable=not progress, unit="img"):
        s = ds[i]
        for g, inst in enumerate(s["instances"]):
            if inst["obj_id"] != obj_id:
                continue
            if K0 is None:
                K0 = np.asarray(inst["K"])
            elif not np.allclose(inst["K"], K0):
                raise PvnetDataError(f"{ds.root}: sample {s['id']}: its K differs from the first sample's; "
                                     "clean-pvnet's layout has one camera.txt for all images")
            cv2.imwrite(str(out / "rgb" / f"{n}.jpg"), s["rgb"][..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
            cv2.imwrite(str(out / "mask" / f"{n}.png"), (s["mask"] == g + 1).astype(np.uint8) * 255)
            np.save(out / "pose" / f"pose{n}.npy", np.concatenate([inst["R"], inst["t"][:, None]], 1))
            n += 1
    if K0 is None:
        raise DatasetError(ds.root, f"has no instance of object {obj_id} to export")
    np.savetxt(out / "camera.txt", K0)
    (out / "diameter.txt").write_text(f"{ds.objects[obj_id]['diameter']}\n")
    return out
