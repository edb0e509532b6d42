"""LINEMOD as clean-pvnet ships it, and clean-pvnet's custom layout, both
ways: in as ``kind: real`` data sets of ours, and ours out in either layout,
written so that clean-pvnet's own code reads them (ASCII PLY, our FPS
keypoints as ``fps.txt``/``farthest.txt``, its COCO-style ``train.json``).
Both layouts hold one object and one mask per image."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import cv2
import numpy as np

from pvnet_data.assets.models import load_mesh, model_ply_bytes, scale_symmetries
from pvnet_data.errors import DatasetError, PvnetDataError
from pvnet_data.formats.common import (SPLIT_AUTO, SPLIT_NAME, ImageWriter, ImportSettings, RealContext, auto_split,
                                       load_checked, read_color_image, read_image, split_hint, staged_output)
from pvnet_data.generation.annotations import instance_annotation
from pvnet_data.geometry import bop_bbox, project_points
from pvnet_data.placed import Placed
from pvnet_data.progress import progress_bar
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import write_json_atomic
from pvnet_data.store.shards import decode_image

log = logging.getLogger(__name__)

__all__ = ["LINEMOD_K", "LINEMOD_IDS", "LINEMOD_SYMMETRIC", "CLEAN_PVNET_LINEMOD_CLASSES", "linemod_classes",
           "linemod_splits", "linemod_split", "linemod_models", "linemod_items", "LinemodContext", "ascii_model_ply",
           "export_clean_pvnet", "export_linemod"]

#: LINEMOD's intrinsics (clean-pvnet's LINEMOD has no camera file).
LINEMOD_K = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
#: LINEMOD class names to BOP object ids.
LINEMOD_IDS = {"ape": 1, "benchvise": 2, "bowl": 3, "cam": 4, "can": 5, "cat": 6, "cup": 7, "driller": 8, "duck": 9,
               "eggbox": 10, "glue": 11, "holepuncher": 12, "iron": 13, "lamp": 14, "phone": 15}
LINEMOD_SYMMETRIC = {"eggbox", "glue"}
#: The classes clean-pvnet's LINEMOD code knows (``linemod_config.linemod_cls_names``,
#: which its Dataset looks each annotation's class up in): the 13 objects of
#: the paper, LINEMOD's 15 but bowl and cup.
CLEAN_PVNET_LINEMOD_CLASSES = ("ape", "benchvise", "cam", "can", "cat", "driller", "duck", "eggbox", "glue",
                               "holepuncher", "iron", "lamp", "phone")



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


def linemod_splits(folder: Path) -> list[str]:
    """The splits a class folder (or a custom folder) has: its split files
    (``train.txt``, ``test.txt``, ...; see :data:`SPLIT_NAME`)."""
    return sorted(p.stem for p in Path(folder).glob("*.txt") if p.is_file() and SPLIT_NAME.fullmatch(p.stem))


def linemod_split(settings: ImportSettings) -> str:
    """The split to import: ``--split`` as given, or for ``auto`` the one split
    every class folder has (a custom folder without split files: all its
    images, as ``train``, the clean-pvnet export's own name for them)."""
    if settings.split != SPLIT_AUTO:
        return settings.split
    root = Path(settings.source)
    if settings.layout == "custom":
        found = linemod_splits(root)
        if found:
            return auto_split(root, "custom folder", found, "split file")
        log.info("%s: --split auto: no split file here, so all the images are imported, as train", root)
        return "train"
    classes = linemod_classes(settings)
    return auto_split(root, "LINEMOD folder", set.intersection(*(set(linemod_splits(root / c)) for c in classes)),
                      f"split file (train.txt, test.txt) that every class folder ({', '.join(classes)}) has")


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
    name = linemod_split(settings)
    items = []
    for cls in linemod_classes(settings):
        d = root if settings.layout == "custom" else root / cls
        split = d / f"{name}.txt"
        if split.is_file():
            idx = _split_indices(split)
        elif settings.layout == "custom":
            idx = sorted(int(p.stem) for p in (d / "rgb").glob("*.jpg") if p.stem.isdigit()) + \
                sorted(int(p.stem) for p in (d / "rgb").glob("*.png") if p.stem.isdigit())
        else:
            raise DatasetError(split, "file not found: LINEMOD's splits are kept apart, so the split file is needed; "
                                      f"this class folder has: {split_hint(linemod_splits(d))}")
        items.extend((cls, i) for i in idx)
    if not items:
        raise DatasetError(root, f"no images in the {name} split")
    return items


def linemod_rgb_suffixes(settings: ImportSettings) -> set[str]:
    """The suffixes of the colour images of ``items``: LINEMOD's ``JPEGImages/``
    holds JPEGs; the custom layout's ``rgb/`` may hold either."""
    if settings.layout != "custom":
        return {".jpg"}
    folder = Path(settings.source) / "rgb"
    return {p.suffix for p in folder.iterdir()} if folder.is_dir() else set()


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

    def make_sample(self, index: int):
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
        rgb, encoded = read_color_image(img_path, self.settings.image_format)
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
            px_all, box = int(visible.sum()), bop_bbox(visible)
        else:
            px_all, box = max(sil.count, int(visible.sum())), sil.bbox()
        inst = instance_annotation(obj_id, R, t, self.K, self.models[obj_id].info.keypoints_3d, visible, px_all, box)
        return self.sample(index, rgb, encoded, None, visible.astype(np.uint16), self.K.copy(), [inst],
                           {"source": str(img_path.relative_to(self.root))})


# --- out --------------------------------------------------------------------------

def ascii_model_ply(path: str | Path) -> bytes:
    """The data set's model (metres) as an ASCII PLY with normals and colours,
    which clean-pvnet's PLY reader (text only under Python 3) reads."""
    return model_ply_bytes(load_mesh(path, "m"), "ascii")


def _selection(ds, obj_id: int) -> tuple[list[tuple[int, int]], list[tuple[int, str]], np.ndarray]:
    """The ``(sample, instance)`` of ``obj_id`` to export, one per image; the
    images skipped because they hold several instances of it (clean-pvnet's
    layouts have one mask per image, which would call the others background);
    and the K of each kept instance, all read from the annotation tables."""
    table = ds.instance_table()
    rows = np.nonzero(table["obj_id"] == obj_id)[0]
    samples, first, counts = np.unique(table["sample"][rows], return_index=True, return_counts=True)
    keep, skipped, Ks = [], [], []
    for sample, r, n in zip(samples.tolist(), rows[first].tolist(), counts.tolist()):
        if n > 1:
            skipped.append((sample, f"{n} instances of object {obj_id}"))
            continue
        keep.append((sample, int(r - np.searchsorted(table["sample"], sample))))  # its place in its sample
        Ks.append(table["K"][r])
    return keep, skipped, np.asarray(Ks, np.float64).reshape(-1, 3, 3)


def _object(ds, obj_id: int | None) -> int:
    if obj_id is None:
        obj_id = min(ds.objects)
    if obj_id not in ds.objects:
        raise DatasetError(ds.root, f"--object: no object {obj_id}; it has {sorted(ds.objects)}")
    return obj_id


def _check_one_K(ds, selection, Ks: np.ndarray, K_expected=None, why: str = "") -> np.ndarray:
    """The one K of the selected instances; refuses a data set whose K varies,
    or differs from ``K_expected``, naming the sample."""
    ok = np.all(np.isclose(Ks, Ks[0]), axis=(1, 2))
    if K_expected is not None:
        ok_expected = np.all(np.isclose(Ks, K_expected, atol=1e-6), axis=(1, 2))
        if not ok_expected.all():
            k = int(np.argmin(ok_expected))
            raise PvnetDataError(f"{ds.root}: sample {selection[k][0]}: its K {np.round(Ks[k], 4).tolist()} "
                                 f"is not {why}")
    if not ok.all():
        raise PvnetDataError(f"{ds.root}: sample {selection[int(np.argmin(ok))][0]}: its K differs from the first "
                             "sample's; clean-pvnet's layouts have one camera for all images")
    return Ks[0]


def _skipped(ds, skipped, obj_id: int, layout: str) -> list[dict]:
    """The skipped images as ``index.json`` lists them, warned about with their
    count and why."""
    ids = ds.sample_ids()
    if skipped:
        log.warning("%s: skipped %d image(s) that hold several instances of object %d: %s has one mask per image, "
                    "which would call the other instances background (index.json lists them)", ds.root,
                    len(skipped), obj_id, layout)
    return [{"sample": ids[i], "why": why} for i, why in skipped]


def _write_image(ds, sample: int, folder: Path, stem: str) -> str:
    """Sample's colour image as stored (JPEG bytes copied, PNG for PNG sources)."""
    data, fmt = ds.encoded_rgb(sample)
    name = f"{stem}.{'jpg' if fmt == 'jpg' else 'png'}"
    (folder / name).write_bytes(data)
    return name


def _instance_mask(mask: Placed, g: int) -> np.ndarray:
    """Instance ``g``'s visible mask, 0/255 uint8, in the whole image."""
    return (mask.full() == g + 1).astype(np.uint8) * 255


def _coco(ds, obj_id: int, entries: list[dict], cls: str, ann_type: str) -> dict:
    """clean-pvnet's COCO-style annotation file (as its ``custom_to_coco`` and
    ``linemod_to_coco`` write it), with our keypoints and exact poses."""
    o = ds.objects[obj_id]
    corner_3d, center_3d = np.asarray(o["corners_3d"]), np.asarray(o["center_3d"])
    fps_3d = np.asarray(o["keypoints_3d"])[:-1]
    images, annotations = [], []
    for k, e in enumerate(entries, 1):
        R, t, K = e["R"], e["t"], e["K"]
        images.append({"file_name": e["file_name"], "height": e["height"], "width": e["width"], "id": k})
        annotations.append({
            "mask_path": e["mask_path"], "image_id": k, "category_id": 1, "id": k,
            "corner_3d": corner_3d.tolist(), "corner_2d": project_points(corner_3d, K, R, t).tolist(),
            "center_3d": center_3d.tolist(), "center_2d": project_points(center_3d[None], K, R, t)[0].tolist(),
            "fps_3d": fps_3d.tolist(), "fps_2d": project_points(fps_3d, K, R, t).tolist(),
            "K": np.asarray(K).tolist(), "pose": np.concatenate([R, t[:, None]], 1).tolist(),
            "data_root": e["data_root"], "type": ann_type, "cls": cls})
    return {"images": images, "annotations": annotations,
            "categories": [{"supercategory": "none", "id": 1, "name": cls}]}


def _symmetry(o: dict) -> dict:
    return {"symmetric": bool(o.get("symmetric")),
            **scale_symmetries(o.get("symmetries_discrete"), o.get("symmetries_continuous"), 1.0)}


def export_clean_pvnet(path, out, obj_id: int | None = None, data_root: str = "data/custom",
                       overwrite: bool = False, progress: bool = True) -> Path:
    """Write one object's samples of the data set at ``path`` in clean-pvnet's
    custom layout, ready for its Dataset without running its conversion.

    ``rgb/{i}.jpg`` (the stored JPEG bytes; ``.png`` for PNG data sets),
    ``mask/{i}.png`` (0/255), ``pose/pose{i}.npy`` (3x4 [R|t], metres),
    ``model.ply`` (ASCII, metres, normals and colours), ``camera.txt``,
    ``diameter.txt`` (metres), ``fps.txt`` (our 8 FPS keypoints, metres),
    ``train.json`` (COCO style, as clean-pvnet's ``custom_to_coco`` writes it;
    paths start with ``data_root``, where clean-pvnet expects the folder),
    ``symmetry.json`` and ``index.json`` (each file's sample id). Images with
    several instances of the object are skipped and counted in ``index.json``.

    Args:
        path: a data set folder or part.
        out: the folder to write (written beside it, then renamed).
        obj_id: the object to export (default: the lowest id).
        data_root: where clean-pvnet will find the folder; paths in train.json start with it.
        overwrite: replace an existing non-empty ``out``.
        progress: show a progress bar.
    """
    ds = open_dataset(path)
    obj_id = _object(ds, obj_id)
    selection, skipped, Ks = _selection(ds, obj_id)
    if not selection:
        raise DatasetError(ds.root, f"has no image with exactly one instance of object {obj_id} to export "
                                    f"({len(skipped)} with several)")
    K0 = _check_one_K(ds, selection, Ks)
    o = ds.objects[obj_id]
    ids = ds.sample_ids()
    with staged_output(out, overwrite, (ds.root,), format="clean-pvnet") as tmp, ImageWriter() as writer:
        for d in ("rgb", "mask", "pose"):
            (tmp / d).mkdir()
        (tmp / "model.ply").write_bytes(ascii_model_ply(o["model_path"]))
        entries, index = [], []
        for n, (sample, g) in enumerate(progress_bar(selection, desc="export clean-pvnet", disable=not progress,
                                             unit="img")):
            mask, instances = ds.read_mask(sample)  # the colour image is copied as stored, never decoded
            inst = instances[g]
            name = _write_image(ds, sample, tmp / "rgb", str(n))
            writer.write(tmp / "mask" / f"{n}.png", _instance_mask(mask, g))
            np.save(tmp / "pose" / f"pose{n}.npy", np.concatenate([inst["R"], inst["t"][:, None]], 1))
            H, W = mask.shape
            entries.append({"file_name": f"{data_root}/rgb/{name}", "mask_path": f"{data_root}/mask/{n}.png",
                            "data_root": f"{data_root}/rgb", "height": H, "width": W, "R": inst["R"],
                            "t": inst["t"], "K": inst["K"]})
            index.append({"file": f"rgb/{name}", "mask": f"mask/{n}.png", "pose": f"pose/pose{n}.npy",
                          "sample": ids[sample], "instance": g})
        np.savetxt(tmp / "camera.txt", K0)
        (tmp / "diameter.txt").write_text(f"{o['diameter']}\n")
        np.savetxt(tmp / "fps.txt", np.asarray(o["keypoints_3d"])[:-1])
        write_json_atomic(tmp / "train.json", _coco(ds, obj_id, entries, "cat", "real"), indent=None)
        write_json_atomic(tmp / "symmetry.json", _symmetry(o))
        write_json_atomic(tmp / "index.json", {"object": obj_id, "exported": index,
                                               "skipped": _skipped(ds, skipped, obj_id, "clean-pvnet's custom layout")})
    log.info("exported %d images of object %d; skipped %d with several instances of it", len(selection), obj_id,
             len(skipped))
    return Path(out)


def _check_class(cls: str | None, obj_id: int, name: str) -> None:
    """Refuse a class clean-pvnet's LINEMOD code does not know (``cls``, or
    the object's name when it is None)."""
    if (cls or name) in CLEAN_PVNET_LINEMOD_CLASSES:
        return
    known = f"the 13 LINEMOD classes that clean-pvnet's LINEMOD code knows ({', '.join(CLEAN_PVNET_LINEMOD_CLASSES)})"
    if cls is None:
        raise PvnetDataError(f"--class: object {obj_id} is named {name!r}, which is not one of {known}; pass "
                             "--class NAME to file it under one of them")
    if cls in LINEMOD_IDS:
        raise PvnetDataError(f"--class {cls}: one of LINEMOD's 15 objects, but not of {known}: its Dataset looks "
                             "each annotation's class up in linemod_cls_names, which leaves out bowl and cup")
    raise PvnetDataError(f"--class {cls}: not one of {known}")


def export_linemod(path, out, obj_id: int | None = None, cls: str | None = None, split: str = "train",
                   overwrite: bool = False, progress: bool = True) -> Path:
    """Write one object's samples of the data set at ``path`` in LINEMOD's layout
    as clean-pvnet ships it, under ``out/{cls}/``: ``JPEGImages/{i:06d}.jpg``,
    ``mask/{i:04d}.png`` (3 channels, as its reader takes the first),
    ``pose/pose{i}.npy``, ``{cls}.ply`` (ASCII, metres), ``farthest.txt`` (our
    8 FPS keypoints), ``{split}.txt`` (the image paths under data/linemod) and
    ``index.json``. clean-pvnet's LINEMOD code hard-codes LINEMOD's K and class
    names, so a K that differs from :data:`LINEMOD_K` is refused, and ``cls``
    must be one of its 13 classes, :data:`CLEAN_PVNET_LINEMOD_CLASSES` (default:
    the object's name, when it is one). Images with several instances of the
    object are skipped, warned about and listed in ``index.json``.

    Args:
        path: a data set folder or part.
        out: the folder to write; the class folder goes under it.
        obj_id: the object to export (default: the lowest id).
        cls: the LINEMOD class to file it under.
        split: the split file to write (``train`` or ``test``).
        overwrite: replace an existing non-empty ``out``.
        progress: show a progress bar.
    """
    ds = open_dataset(path)
    obj_id = _object(ds, obj_id)
    o = ds.objects[obj_id]
    _check_class(cls, obj_id, o["name"])
    cls = cls or o["name"]
    selection, skipped, Ks = _selection(ds, obj_id)
    if len(selection) < 2:
        raise DatasetError(ds.root, f"has {len(selection)} image(s) with one instance of object {obj_id} "
                                    f"({len(skipped)} with several); clean-pvnet's split-file reader needs at least 2")
    _check_one_K(ds, selection, Ks, LINEMOD_K, "LINEMOD's, which clean-pvnet's LINEMOD code hard-codes")
    ids = ds.sample_ids()
    with staged_output(out, overwrite, (ds.root,), format="linemod") as tmp, ImageWriter() as writer:
        d = tmp / cls
        for sub in ("JPEGImages", "mask", "pose"):
            (d / sub).mkdir(parents=True)
        (d / f"{cls}.ply").write_bytes(ascii_model_ply(o["model_path"]))
        np.savetxt(d / "farthest.txt", np.asarray(o["keypoints_3d"])[:-1])
        lines, index = [], []
        for n, (sample, g) in enumerate(progress_bar(selection, desc="export linemod", disable=not progress,
                                                     unit="img")):
            mask, instances = ds.read_mask(sample)
            inst = instances[g]
            data, fmt = ds.encoded_rgb(sample)
            if fmt == "jpg":  # the stored bytes: no decoding, no loss
                (d / "JPEGImages" / f"{n:06d}.jpg").write_bytes(data)
            else:  # its reader takes .jpg names only
                rgb = decode_image(np.frombuffer(data, np.uint8), color=True, bgr=True)
                writer.write(d / "JPEGImages" / f"{n:06d}.jpg", rgb, (cv2.IMWRITE_JPEG_QUALITY, 100))
            m = _instance_mask(mask, g)
            writer.write(d / "mask" / f"{n:04d}.png", np.dstack([m, m, m]))
            np.save(d / "pose" / f"pose{n}.npy", np.concatenate([inst["R"], inst["t"][:, None]], 1))
            lines.append(f"data/linemod/{cls}/JPEGImages/{n:06d}.jpg")
            index.append({"file": f"{cls}/JPEGImages/{n:06d}.jpg", "sample": ids[sample], "instance": g,
                          "reencoded": fmt != "jpg"})
        (d / f"{split}.txt").write_text("\n".join(lines) + "\n")
        write_json_atomic(d / "symmetry.json", _symmetry(o))
        write_json_atomic(tmp / "index.json", {"object": obj_id, "class": cls, "split": split, "exported": index,
                                               "skipped": _skipped(ds, skipped, obj_id, "LINEMOD's layout")})
    log.info("exported %d images of object %d as %s; skipped %d with several instances of it", len(selection),
             obj_id, cls, len(skipped))
    return Path(out)
