"""BOP-webdataset in: a folder of ``shard-*.tar`` (ours, or the organisers'
``train_pbr_web``, MegaPose-GSO and MegaPose-ShapeNetCore shards) as a
``kind: real`` data set of ours, through the import job (:mod:`pvnet_data.formats.real`).

The tars are read as streams: the plan reads only their headers
(:func:`webdataset_items`: each key's members, where they lie, checked
against ``key_to_shard.json`` and the file's length), and a worker reads the
members of the images it makes, shard by shard, holding one tar's headers at
a time. Each key ``{scene_id:06d}_{im_id:06d}`` needs ``rgb.jpg``,
``rgb.png`` or ``gray.tiff``, ``camera.json``, ``gt.json`` and
``mask_visib.json``; ``depth.png``, ``gt_info.json`` (else the whole
silhouette is rendered) and ``mask.json`` are optional.

The models: ``--models DIR`` (a folder holding BOP's ``models/``), else the
``models/`` beside the shards (our export), else the one above them (a BOP
data set's ``train_pbr_web/``). The MegaPose shards come without models
(bop_toolkit's docs/bop_challenge_2023_training_datasets.md: GSO's meshes
must be centred and scaled into the unit sphere, then by 0.1; ShapeNet's
scaled by 0.1): give them as BOP models with ``--models``.
"""

from __future__ import annotations

import json
import re
import tarfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from pvnet_data.errors import DatasetError
from pvnet_data.formats.bop import bop_models
from pvnet_data.formats.bop_webdataset import rle_to_mask
from pvnet_data.formats.common import ImportSettings, RealContext, k_from_file, plain_rgb_format
from pvnet_data.store.images import decode_image_file

__all__ = ["WDS_LAYOUT", "webdataset_models_root", "webdataset_models", "webdataset_items",
           "webdataset_rgb_suffixes", "WebdatasetContext"]

WDS_LAYOUT = "bop-webdataset"
_SHARD = re.compile(r"shard-(\d+)\.tar")
_KEY = re.compile(r"(\d+)_(\d+)")
_COLOUR = ("rgb.jpg", "rgb.png", "gray.tiff")
_NEEDED = ("camera.json", "gt.json", "mask_visib.json")


def webdataset_models_root(settings: ImportSettings) -> Path:
    """The folder whose ``models/`` the import reads (module docstring);
    refused, saying what to give, when there is none."""
    src = Path(settings.source)
    given = getattr(settings, "models", None)
    candidates = [Path(given)] if given else [src, src.parent]
    for root in candidates:
        if (root / "models" / "models_info.json").is_file():
            return root
        if root.name == "models" and (root / "models_info.json").is_file():
            return root.parent
    if given:
        raise DatasetError(Path(given), "--models: expected a folder holding models/models_info.json and "
                                        "models/obj_XXXXXX.ply (BOP's models, millimetres), or that models/ folder")
    raise DatasetError(src, "no models/models_info.json beside the shards nor in the folder above them; the "
                            "MegaPose-GSO and MegaPose-ShapeNetCore shards come without models (their meshes must "
                            "first be scaled as bop_toolkit's docs/bop_challenge_2023_training_datasets.md says): "
                            "give BOP models (obj_XXXXXX.ply in mm, models_info.json) with --models DIR")


def webdataset_models(settings: ImportSettings) -> dict:
    """obj_id -> (model, symmetries), as :func:`pvnet_data.formats.bop.bop_models` reads BOP's models."""
    return bop_models(replace(settings, source=webdataset_models_root(settings)))


def _shards(source: Path) -> dict[int, Path]:
    shards = {int(m.group(1)): p for p in sorted(source.iterdir()) if (m := _SHARD.fullmatch(p.name))}
    if not shards:
        raise DatasetError(source, "no shard-NNNNNN.tar here (expected a BOP-webdataset folder)")
    return shards


def _scan(path: Path) -> dict[str, dict[str, tuple[int, int]]]:
    """key -> {member suffix: (data offset, size)} of one tar, from its headers
    alone; a tar cut short (a member reaching past the file's end) or not a
    tar is refused, naming it."""
    length = path.stat().st_size
    keys: dict = {}
    try:
        with tarfile.open(path, "r:") as tar:
            for m in tar:
                if not m.isfile():
                    continue
                if m.offset_data + m.size > length:
                    raise DatasetError(path, f"cut short: member {m.name} needs {m.offset_data + m.size} bytes, "
                                             f"the file has {length} (an interrupted download?)")
                key, _, suffix = Path(m.name).name.partition(".")
                keys.setdefault(key, {})[suffix] = (m.offset_data, m.size)
    except tarfile.TarError as exc:
        raise DatasetError(path, f"not a readable tar ({exc})") from None
    return keys


def webdataset_items(settings: ImportSettings) -> list[tuple[int, str]]:
    """``(shard number, key)`` of every image, in shard then member order,
    checked before anything is written: every key has the members it needs,
    and ``key_to_shard.json`` (when there is one) names a shard that holds it."""
    source = Path(settings.source)
    items, where = [], {}
    for number, path in _shards(source).items():
        for key, members in _scan(path).items():
            m = _KEY.fullmatch(key)
            if m is None:
                raise DatasetError(path, f"key {key!r}: expected SCENE_IMAGE (digits, as 000001_000002)")
            if settings.scenes and int(m.group(1)) not in settings.scenes:
                continue
            missing = [s for s in _NEEDED if s not in members]
            if not any(c in members for c in _COLOUR):
                missing.insert(0, "rgb.jpg (or rgb.png, gray.tiff)")
            if missing:
                raise DatasetError(path, f"key {key}: no {', '.join(missing)} member")
            if key in where:
                raise DatasetError(path, f"key {key}: also in shard-{where[key]:06d}.tar")
            where[key] = number
            items.append((number, key))
    index = source / "key_to_shard.json"
    if index.is_file():
        try:
            table = json.loads(index.read_text())
        except json.JSONDecodeError as exc:
            raise DatasetError(index, f"not valid JSON (line {exc.lineno}: {exc.msg})") from None
        for key, shard in table.items():
            if settings.scenes and _KEY.fullmatch(key) and int(key.split("_")[0]) not in settings.scenes:
                continue
            if where.get(key) != shard:
                held = f"shard-{where[key]:06d}.tar holds it" if key in where else "no shard here holds it"
                raise DatasetError(index, f"key {key}: in shard-{int(shard):06d}.tar, it says, but {held}")
    if not items:
        raise DatasetError(source, "no images to import")
    return items


def webdataset_rgb_suffixes(settings: ImportSettings) -> set[str]:
    """The colour members' suffixes (``.jpg``, ``.png``, ``.tiff``) of the first
    shard: the organisers' shards keep one kind throughout, as ours do."""
    first = next(iter(_shards(Path(settings.source)).values()))
    return {"." + s.rsplit(".", 1)[1] for members in _scan(first).values() for s in members if s in _COLOUR}


class WebdatasetContext(RealContext):
    """Worker side: images made from their tars' members, one tar open at a time."""

    def __init__(self, settings: ImportSettings, renderer_factory):
        self.settings = settings
        self.source = Path(settings.source)
        self.models = {k: m for k, (m, _) in webdataset_models(settings).items()}
        self.items = webdataset_items(settings)
        self.paths = _shards(self.source)
        self._factory = renderer_factory
        self._open: tuple | None = None  # (shard number, file, its members)

    def _members(self, number: int, key: str) -> tuple[Path, dict[str, bytes]]:
        if self._open is None or self._open[0] != number:
            if self._open is not None:
                self._open[1].close()
            path = self.paths[number]
            self._open = (number, open(path, "rb"), _scan(path))
        _, f, table = self._open
        out = {}
        for suffix, (offset, size) in table.get(key, {}).items():
            f.seek(offset)
            out[suffix] = f.read(size)
        return self.paths[number], out

    def close(self) -> None:
        if self._open is not None:
            self._open[1].close()
            self._open = None

    def make_sample(self, index: int):
        number, key = self.items[index]
        path, m = self._members(number, key)
        where = f"{key}"

        def parsed(suffix):
            try:
                return json.loads(m[suffix])
            except (KeyError, json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise DatasetError(path, f"key {key}: {key}.{suffix} is missing or not valid JSON ({exc})") from None

        cam, gts = parsed("camera.json"), parsed("gt.json")
        colour = next(c for c in _COLOUR if c in m)
        data = np.frombuffer(m[colour], np.uint8)
        image = decode_image_file(data, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION, f"{path}: {key}.{colour}")
        fmt = plain_rgb_format(m[colour])
        encoded = (data, fmt) if fmt is not None and self.settings.image_format in (None, fmt) else None
        rgb = np.ascontiguousarray(image[..., ::-1])
        H, W = rgb.shape[:2]
        K = k_from_file(_field(path, key, "camera.json", cam, "cam_K", (3, 3)), self.settings.pixel_convention)
        depth = None
        if "depth.png" in m:
            raw = decode_image_file(np.frombuffer(m["depth.png"], np.uint8), cv2.IMREAD_UNCHANGED,
                                    f"{path}: {key}.depth.png")
            depth = raw.astype(np.float32) * float(cam.get("depth_scale", 1.0)) / 1000.0
        visib = parsed("mask_visib.json")
        infos = parsed("gt_info.json") if "gt_info.json" in m else None
        mask = np.zeros((H, W), np.uint16)
        instances, overlap, unknown = [], 0, 0
        for g, gt in enumerate(gts):
            obj_id = int(_field(path, key, "gt.json", gt, "obj_id"))
            if obj_id not in self.models:
                unknown += 1
                continue
            R = _field(path, key, "gt.json", gt, "cam_R_m2c", (3, 3))
            t = _field(path, key, "gt.json", gt, "cam_t_m2c", (3,)) / 1000.0
            if str(g) not in visib:
                raise DatasetError(path, f"key {key}: {key}.mask_visib.json has no mask of instance {g}")
            try:
                visible = rle_to_mask(visib[str(g)], (H, W), f"key {key}: {key}.mask_visib.json instance {g}")
            except ValueError as exc:
                raise DatasetError(path, str(exc)) from None
            whole = None if infos is None or g >= len(infos) else (
                int(_field(path, key, "gt_info.json", infos[g], "px_count_all")),
                _field(path, key, "gt_info.json", infos[g], "bbox_obj"))
            overlap += self.add_instance(mask, instances, obj_id, R, t, K, visible, whole)
        params = {"source": f"{path.name}/{where}", "mask_visib_overlap_px": overlap, "unknown_objects": unknown}
        if "cam_R_w2c" in cam and "cam_t_w2c" in cam:  # the camera in the scene's frame (BOP's mm; ours in metres)
            params["cam_R_w2c"] = _field(path, key, "camera.json", cam, "cam_R_w2c", (3, 3)).tolist()
            params["cam_t_w2c"] = (_field(path, key, "camera.json", cam, "cam_t_w2c", (3,)) / 1000.0).tolist()
        return self.sample(index, rgb, encoded, depth, mask, K, instances, params)


def _field(path: Path, key: str, member: str, table, name: str, shape: tuple | None = None):
    """``table[name]`` of a JSON member, as an array of ``shape`` when given;
    refused, naming the shard, key and member, when missing or of another size."""
    try:
        value = table[name]
    except (KeyError, TypeError, IndexError):
        raise DatasetError(path, f"key {key}: {key}.{member} has no {name!r}") from None
    if shape is None:
        return value
    arr = np.asarray(value, np.float64)
    if arr.size != int(np.prod(shape)):
        raise DatasetError(path, f"key {key}: {key}.{member} {name} has {arr.size} numbers, expected "
                                 f"{int(np.prod(shape))}")
    return arr.reshape(shape)
