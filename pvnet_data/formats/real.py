"""Real data in: the BOP format (LM, LM-O, YCB-V, T-LESS, ...), LINEMOD as
clean-pvnet ships it, and clean-pvnet's custom layout, imported as data sets in
our format with ``kind: real``, usable everywhere (as Cut-and-Paste sources, by
``truncate``, the trainer and the evaluator).

Every malformed input is a :class:`DatasetError` naming the file and the entry.
Models get keypoints as ours do; BOP's symmetries come along (in metres).
Visible masks come from the layout; the whole silhouette (``px_count_all``,
``bbox_obj``) from ``scene_gt_info.json`` when there is one, else rendered from
the mesh and pose.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pvnet_data.generation.annotations import instance_annotation
from pvnet_data.errors import DatasetError
from pvnet_data.geometry import bbox_xywh

log = logging.getLogger(__name__)

#: LINEMOD's intrinsics (clean-pvnet's LINEMOD has no camera file).
LINEMOD_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
#: LINEMOD class names to BOP object ids.
LINEMOD_IDS = {"ape": 1, "benchvise": 2, "bowl": 3, "cam": 4, "can": 5, "cat": 6, "cup": 7, "driller": 8, "duck": 9,
               "eggbox": 10, "glue": 11, "holepuncher": 12, "iron": 13, "lamp": 14, "phone": 15}
LINEMOD_SYMMETRIC = {"eggbox", "glue"}


@dataclass(frozen=True)
class ImportSettings:
    """What ``pvnet-data import`` was asked for (picklable: workers get it)."""

    layout: str  # bop, linemod, custom
    source: Path
    out: Path
    split: str = "test"
    scenes: tuple = ()
    objects: tuple = ()
    classes: tuple = ()  # linemod: class folders to import (default: all)
    shard_size: int = 256
    image_format: str = "png"
    keypoints: int = 8

    def to_dict(self) -> dict:
        return {"layout": self.layout, "source": str(self.source), "split": self.split, "scenes": list(self.scenes),
                "objects": list(self.objects), "classes": list(self.classes), "shard_size": self.shard_size,
                "image_format": self.image_format, "keypoints": self.keypoints}


def _read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise DatasetError(path, "file not found") from None
    except json.JSONDecodeError as exc:
        raise DatasetError(path, f"not valid JSON (line {exc.lineno}: {exc.msg})") from None


def _entry(path: Path, table: dict, key: str, field_name: str, shape: tuple | None = None):
    try:
        value = table[field_name]
    except (KeyError, TypeError):
        raise DatasetError(path, f"entry {key}: missing {field_name!r}") from None
    if shape is not None:
        arr = np.asarray(value, np.float64)
        if arr.size != int(np.prod(shape)):
            raise DatasetError(path, f"entry {key}: {field_name} has {arr.size} numbers, expected {int(np.prod(shape))}")
        return arr.reshape(shape)
    return value


def _read_image(path: Path, color: bool):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR if color else cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(path, "cannot read this image (missing, or not a png/jpg)")
    if color:
        return np.ascontiguousarray(img[..., ::-1])
    return img


def check_units(path, diameter_m: float, units: str) -> str | None:
    """A warning when a model's diameter is implausible for its declared units
    (objects of this field are 5 mm to 3 m across), naming the likely unit."""
    if diameter_m < 0.005:
        likely = "m" if diameter_m * 1000 >= 0.005 else "unknown"
        return (f"{path}: diameter {diameter_m * 1000:.3f} mm in the declared units {units!r} is implausibly small; "
                f"the file is likely in {'metres' if likely == 'm' else 'other units'} (units: m)")
    if diameter_m > 3.0:
        return (f"{path}: diameter {diameter_m:.1f} m in the declared units {units!r} is implausibly large; "
                "the file is likely in millimetres (units: mm)")
    return None


def _load(path: Path, units: str, obj_id: int, name: str, keypoints: int, symmetric: bool):
    from pvnet_data.assets.models import load_model

    model = load_model(path, units, obj_id, name, keypoint_count=keypoints, symmetric=symmetric)
    warning = check_units(path, model.info.diameter, units)
    if warning:
        log.warning(warning)
    return model


# --- BOP --------------------------------------------------------------------------

def _bop_split_dir(root: Path, split: str) -> Path:
    candidates = sorted(p for p in root.iterdir() if p.is_dir() and (p.name == split or p.name.startswith(split + "_")))
    if not candidates:
        raise DatasetError(root, f"no {split}/ (or {split}_*/) folder of scenes here: expected a BOP data set folder")
    return candidates[0]


def bop_models(settings: ImportSettings) -> dict:
    root = Path(settings.source)
    mdir = root / "models"
    info = _read_json(mdir / "models_info.json")
    models = {}
    for key, entry in sorted(info.items(), key=lambda kv: int(kv[0])):
        obj_id = int(key)
        if settings.objects and obj_id not in settings.objects:
            continue
        disc = [np.asarray(m, np.float64).reshape(4, 4) for m in entry.get("symmetries_discrete", [])]
        cont = entry.get("symmetries_continuous", [])
        model = _load(mdir / f"obj_{obj_id:06d}.ply", "mm", obj_id, f"obj_{obj_id:06d}", settings.keypoints,
                      bool(disc or cont))
        extra = {}
        if disc or cont:
            for T in disc:
                T[:3, 3] /= 1000.0
            extra = {"symmetries_discrete": [T.ravel().tolist() for T in disc],
                     "symmetries_continuous": [{"axis": list(c["axis"]), "offset": [v / 1000.0 for v in
                                                                                  c.get("offset", [0, 0, 0])]}
                                               for c in cont]}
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
        gt = _read_json(scene / "scene_gt.json")
        items.extend((scene.name, int(im)) for im in sorted(gt, key=int))
    if not items:
        raise DatasetError(split, "no scenes with scene_gt.json to import")
    return items


class _RealContext:
    """What both importers share: their models and a renderer, made on first
    use, for whole silhouettes the layout does not give."""

    models: dict
    _factory = None
    renderer = None

    def whole(self, obj_id, R, t, K):
        from pvnet_data.generation.renders import whole_silhouette

        if self.renderer is None:
            self.renderer = self._factory()
            for oid, model in self.models.items():
                self.renderer.add_object(oid, model.mesh)
        return whole_silhouette(self.renderer, self.models[obj_id], R, t, K)


class BopContext(_RealContext):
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
            self._scenes[name] = (_read_json(d / "scene_gt.json"), _read_json(d / "scene_camera.json"),
                                  _read_json(info) if info.exists() else None)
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
        K = _entry(d / "scene_camera.json", cam, key, "cam_K", (3, 3))
        rgb_dir = "rgb" if (d / "rgb").is_dir() else "gray"
        rgb = _read_image(self._image_path(d, rgb_dir, im), color=True)
        H, W = rgb.shape[:2]
        depth = None
        dpath = self._image_path(d, "depth", im)
        if dpath.exists():
            raw = _read_image(dpath, color=False)
            depth = raw.astype(np.float32) * float(cam.get("depth_scale", 1.0)) / 1000.0
        mask = np.zeros((H, W), np.uint16)
        instances = []
        for g, gt in enumerate(gt_all[key]):
            obj_id = int(_entry(d / "scene_gt.json", gt, f"{key}[{g}]", "obj_id"))
            if obj_id not in self.models:
                continue
            R = _entry(d / "scene_gt.json", gt, f"{key}[{g}]", "cam_R_m2c", (3, 3))
            t = _entry(d / "scene_gt.json", gt, f"{key}[{g}]", "cam_t_m2c", (3,)) / 1000.0
            mpath = d / "mask_visib" / f"{im:06d}_{g:06d}.png"
            visible = _read_image(mpath, color=False) > 0
            if visible.shape != (H, W):
                raise DatasetError(mpath, f"mask is {visible.shape[1]}x{visible.shape[0]}, the image {W}x{H}")
            visible &= mask == 0
            mask[visible] = len(instances) + 1
            gi = info_all.get(key, [])[g] if info_all is not None and len(info_all.get(key, [])) > g else None
            if gi is not None:
                px_all = int(_entry(d / "scene_gt_info.json", gi, f"{key}[{g}]", "px_count_all"))
                box = [int(v) for v in _entry(d / "scene_gt_info.json", gi, f"{key}[{g}]", "bbox_obj")]
            else:
                sil = self.whole(obj_id, R, t, K)
                px_all, box = (sil.count, sil.bbox()) if sil is not None else (0, [-1, -1, -1, -1])
            px_all = max(px_all, int(visible.sum()))
            instances.append(instance_annotation(obj_id, R, t, K, self.models[obj_id].info.keypoints_3d, visible,
                                                 px_all, box))
        return {"index": index, "kind": "real", "rgb": rgb, "depth": depth, "mask": mask, "K": K,
                "instances": instances, "params": {"source": f"{self.split.name}/{scene}/{im:06d}"}}


# --- LINEMOD (clean-pvnet) and clean-pvnet's custom layout -------------------------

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
        models[obj_id] = (_load(root / "model.ply", "m", obj_id, root.name, settings.keypoints, False), {})
        return models
    for cls in linemod_classes(settings):
        obj_id = LINEMOD_IDS.get(cls)
        if obj_id is None:
            raise DatasetError(root / cls, f"unknown LINEMOD class {cls!r} (expected one of {sorted(LINEMOD_IDS)})")
        models[obj_id] = (_load(root / cls / f"{cls}.ply", "m", obj_id, cls, settings.keypoints,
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


class LinemodContext(_RealContext):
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
        rgb = _read_image(img_path, color=True)
        m = _read_image(mask_path, color=False)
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


# --- the job ------------------------------------------------------------------------

def import_context(settings, renderer_factory):
    return BopContext(settings, renderer_factory) if settings.layout == "bop" else \
        LinemodContext(settings, renderer_factory)


def _source_digest(settings: ImportSettings, items) -> str:
    h = hashlib.sha256(json.dumps({k: v for k, v in settings.to_dict().items() if k != "source"},
                                  sort_keys=True).encode())
    h.update(repr(items).encode())
    root = Path(settings.source)
    for p in sorted(root.rglob("*.json"))[:2000]:
        h.update(f"{p.relative_to(root)}:{p.stat().st_size}".encode())
    return h.hexdigest()[:16]


def import_job(settings: ImportSettings):
    from pvnet_data.generation.jobs import Job, PartPlan

    if not Path(settings.source).is_dir():
        raise DatasetError(settings.source, "no such folder")
    if settings.layout == "bop":
        models, items = bop_models(settings), bop_items(settings)
    else:
        models, items = linemod_models(settings), linemod_items(settings)
    plan = PartPlan(settings.split, "real", len(items), settings.shard_size, import_context,
                    {"layout": settings.layout})
    return Job(root=Path(settings.out), digest=_source_digest(settings, items),
               manifest={"name": f"{Path(settings.source).name}-{settings.split}",
                         "source": {"path": str(settings.source), "layout": settings.layout, "split": settings.split,
                                    "name": Path(settings.source).name, "spec_hash": ""},
                         "import": settings.to_dict(), "spec": None},
               objects=[(m, {"num_keypoints": settings.keypoints, **extra}) for m, extra in models.values()],
               plans=[plan], image_format=settings.image_format)


def import_dataset(settings: ImportSettings, renderer_factory, workers: int = 1, progress: bool = True,
                   overwrite: bool = False, gl: str | None = None) -> Path:
    from pvnet_data.generation.jobs import run_job

    return run_job(settings, (), lambda: import_job(settings), renderer_factory, max(1, int(workers)), progress,
                   overwrite, gl)


