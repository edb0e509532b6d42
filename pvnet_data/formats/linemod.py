"""LINEMOD as clean-pvnet ships it, and clean-pvnet's custom layout, both
ways: in as ``kind: real`` data sets of ours, and ours out in clean-pvnet's
custom layout (``rgb/``, ``mask/``, ``pose/``, ``model.ply``, ``camera.txt``,
``diameter.txt``)."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from pvnet_data.errors import DatasetError, PvnetDataError
from pvnet_data.formats.common import ImportSettings, RealContext, load_checked, read_image
from pvnet_data.generation.annotations import instance_annotation
from pvnet_data.geometry import bbox_xywh
from pvnet_data.store.dataset import open_dataset

__all__ = ["LINEMOD_K", "LINEMOD_IDS", "LINEMOD_SYMMETRIC", "linemod_classes", "linemod_models", "linemod_items",
           "LinemodContext", "export_clean_pvnet"]

#: LINEMOD's intrinsics (clean-pvnet's LINEMOD has no camera file).
LINEMOD_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
#: LINEMOD class names to BOP object ids.
LINEMOD_IDS = {"ape": 1, "benchvise": 2, "bowl": 3, "cam": 4, "can": 5, "cat": 6, "cup": 7, "driller": 8, "duck": 9,
               "eggbox": 10, "glue": 11, "holepuncher": 12, "iron": 13, "lamp": 14, "phone": 15}
LINEMOD_SYMMETRIC = {"eggbox", "glue"}



# --- in ---------------------------------------------------------------------------

def _split_indices(path: Path) -> list[int]:
    """Image indices listed in a split file: numbers, or paths whose name holds one."""
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        m = re.search(r"(\d+)(?=\D*$)", Path(line).name)
        if m is None:
            raise DatasetError(path, f"line {n}: expected an image index or a file name with one, got {line!r}")
        out.append(int(m.group(1)))
    return out


def linemod_classes(settings: ImportSettings) -> list[str]:
    root = Path(settings.source)
    if settings.layout == "custom":
        return ["custom"]
    names = [p.name for p in sorted(root.iterdir()) if p.is_dir() and (p / "JPEGImages").is_dir()]
    if settings.classes:
        missing = [c for c in settings.classes if c not in names]
        if missing:
            raise DatasetError(root / missing[0], "no such class folder with JPEGImages/")
        names = list(settings.classes)
    if not names:
        raise DatasetError(root, "no class folders with JPEGImages/: expected clean-pvnet's LINEMOD layout")
    return names


def linemod_models(settings: ImportSettings) -> dict:
    root = Path(settings.source)
    models = {}
    if settings.layout == "custom":
        obj_id = settings.objects[0] if settings.objects else 1
        models[obj_id] = (load_checked(root / "model.ply", "m", obj_id, root.name, settings.keypoints, False), {})
        return models
    for cls in linemod_classes(settings):
        obj_id = LINEMOD_IDS.get(cls)
        if obj_id is None:
            raise DatasetError(root / cls, f"unknown LINEMOD class {cls!r} (expected one of {sorted(LINEMOD_IDS)})")
        models[obj_id] = (load_checked(root / cls / f"{cls}.ply", "m", obj_id, cls, settings.keypoints,
                                cls in LINEMOD_SYMMETRIC), {})
    return models


def linemod_items(settings: ImportSettings) -> list[tuple[str, int]]:
    root = Path(settings.source)
    items = []
    for cls in linemod_classes(settings):
        d = root if settings.layout == "custom" else root / cls
        split = d / f"{settings.split}.txt"
        if split.is_file():
            idx = _split_indices(split)
        elif settings.layout == "custom":
            idx = sorted(int(p.stem) for p in (d / "rgb").glob("*.jpg") if p.stem.isdigit()) + \
                sorted(int(p.stem) for p in (d / "rgb").glob("*.png") if p.stem.isdigit())
        else:
            raise DatasetError(split, "file not found: LINEMOD's splits are kept apart, so the split file is needed")
        items.extend((cls, i) for i in idx)
    if not items:
        raise DatasetError(root, f"no images in the {settings.split} split")
    return items


class LinemodContext(RealContext):
    def __init__(self, settings: ImportSettings, renderer_factory):
        self.settings = settings
        self.root = Path(settings.source)
        self.models = {k: m for k, (m, _) in linemod_models(settings).items()}
        self.items = linemod_items(settings)
        self.K = LINEMOD_K
        if settings.layout == "custom":
            cam = self.root / "camera.txt"
            try:
                self.K = np.loadtxt(cam).reshape(3, 3)
            except (OSError, ValueError) as exc:
                raise DatasetError(cam, f"expected a 3x3 matrix of numbers ({exc})") from None
        self._factory = renderer_factory

    def make_sample(self, index: int) -> dict:
        cls, i = self.items[index]
        custom = self.settings.layout == "custom"
        d = self.root if custom else self.root / cls
        obj_id = next(iter(self.models)) if custom else LINEMOD_IDS[cls]
        if custom:
            img_path = next((p for p in (d / "rgb" / f"{i}.jpg", d / "rgb" / f"{i}.png") if p.exists()),
                            d / "rgb" / f"{i}.jpg")
            mask_path = d / "mask" / f"{i}.png"
        else:
            img_path = d / "JPEGImages" / f"{i:06d}.jpg"
            mask_path = d / "mask" / f"{i:04d}.png"
        rgb = read_image(img_path, color=True)
        m = read_image(mask_path, color=False)
        if m.ndim == 3:
            m = m.max(axis=2)
        visible = m > 0
        pose_path = d / "pose" / f"pose{i}.npy"
        try:
            pose = np.load(pose_path)
        except (OSError, ValueError) as exc:
            raise DatasetError(pose_path, f"cannot read the pose ({exc})") from None
        if pose.shape not in ((3, 4), (4, 4)):
            raise DatasetError(pose_path, f"pose has shape {pose.shape}, expected 3x4 [R|t] in metres")
        R, t = pose[:3, :3].astype(np.float64), pose[:3, 3].astype(np.float64)
        sil = self.whole(obj_id, R, t, self.K)
        if sil is None:
            px_all, box = int(visible.sum()), bbox_xywh(visible)
        else:
            px_all, box = max(sil.count, int(visible.sum())), sil.bbox()
        inst = instance_annotation(obj_id, R, t, self.K, self.models[obj_id].info.keypoints_3d, visible, px_all, box)
        return {"index": index, "kind": "real", "rgb": rgb, "depth": None, "mask": visible.astype(np.uint16),
                "K": self.K.copy(), "instances": [inst], "params": {"source": str(img_path.relative_to(self.root))}}



# --- out --------------------------------------------------------------------------

def _write_model(info: dict, path: Path) -> None:
    shutil.copyfile(info["model_path"], path)  # our models/ copies are metres already


def export_clean_pvnet(path, out, obj_id: int | None = None, progress: bool = True) -> Path:
    """Write one object's samples of the data set at ``path`` in clean-pvnet's custom
    layout: ``rgb/{i}.jpg``, ``mask/{i}.png`` (0/255), ``pose/pose{i}.npy`` (3x4,
    metres), ``model.ply`` (metres), ``camera.txt``, ``diameter.txt``. clean-pvnet
    has one K for the whole folder: samples whose K differs from the first are
    refused with an error naming them."""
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
