"""HDF5 shards: the unit of storage, of work and of verification.

One shard holds consecutive samples of one part of a data set (``renders``,
later ``composites``, ...). It is written under a temporary name and renamed
when complete, so a shard file that exists is whole. The layout is in
``docs/format.md``; this module is its only writer and reader.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pvnet_data.errors import DatasetError
from pvnet_data.geometry import bbox_xywh

SHARD_FORMAT = "pvnet-data/shard"
SHARD_FORMAT_VERSION = 1
INSTANCE_FIELDS = {  # name: (dtype, trailing shape or None for per-keypoint)
    "obj_id": ("i4", ()), "R": ("f8", (3, 3)), "t": ("f8", (3,)), "K": ("f8", (3, 3)),
    "keypoints_2d": ("f8", None), "visib_fract": ("f8", ()), "px_count_all": ("i8", ()),
    "px_count_visib": ("i8", ()), "bbox_obj": ("i4", (4,)), "bbox_visib": ("i4", (4,)),
}


@dataclass(frozen=True)
class Boxed:
    """An image that is zero outside a box: ``crop`` placed at (x, y) in a
    ``shape`` image. Generators hand masks and depth to the writer this way,
    so that no full-size array is made only to be cropped again."""

    crop: np.ndarray
    x: int
    y: int
    shape: tuple

    def full(self) -> np.ndarray:
        out = np.zeros(self.shape, self.crop.dtype)
        out[self.y:self.y + self.crop.shape[0], self.x:self.x + self.crop.shape[1]] = self.crop
        return out


def _boxed(image) -> Boxed:
    """``image`` as a :class:`Boxed` tight around its non-zero pixels (at least 1x1)."""
    if isinstance(image, Boxed):
        return image
    image = np.asarray(image)
    x, y, w, h = bbox_xywh(image != 0)
    if w <= 0:
        x, y, w, h = 0, 0, 1, 1
    return Boxed(image[y:y + h, x:x + w], x, y, image.shape)


def _value_at(image, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Values of a full array or a :class:`Boxed` at integer pixels (0 outside)."""
    if isinstance(image, Boxed):
        crop, x0, y0 = image.crop, image.x, image.y
    else:
        crop, x0, y0 = np.asarray(image), 0, 0
    cx, cy = xs - x0, ys - y0
    ok = (cx >= 0) & (cy >= 0) & (cx < crop.shape[1]) & (cy < crop.shape[0])
    out = np.zeros(len(xs), crop.dtype)
    out[ok] = crop[cy[ok], cx[ok]]
    return out


def keypoint_flags(sample: dict, keypoints_3d: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per instance, ``(in_image, visible)`` (K+1,) bool for its keypoints: in the
    image when the pixel holding the keypoint is; visible when, besides, that pixel
    shows this instance (its visible mask) and, where depth is stored, the depth
    there is the keypoint's own (within 2 mm + 1 % of its depth), which a keypoint
    hidden by the object itself or by another instance fails. ``keypoints_3d``
    maps obj_id to (K+1, 3); instances of unknown objects get all False."""
    H, W = sample["rgb"].shape[:2]
    out = []
    for i, inst in enumerate(sample["instances"]):
        kp = np.asarray(inst["keypoints_2d"], np.float64)
        px = np.floor(kp + 0.5).astype(np.int64)  # the pixel whose centre is nearest
        inside = np.all(np.isfinite(kp), 1) & (px[:, 0] >= 0) & (px[:, 1] >= 0) & (px[:, 0] < W) & (px[:, 1] < H)
        px = np.where(inside[:, None], px, 0)
        visible = inside & (_value_at(sample["mask"], px[:, 0], px[:, 1]) == i + 1)
        kp3 = keypoints_3d.get(inst["obj_id"])
        if sample.get("depth") is not None and kp3 is not None:
            z = (np.asarray(kp3) @ np.asarray(inst["R"]).T + np.asarray(inst["t"]))[:, 2]
            d = _value_at(sample["depth"], px[:, 0], px[:, 1]).astype(np.float64)
            visible &= np.abs(d - z) <= 0.002 + 0.01 * np.abs(z)
        elif kp3 is None:
            visible &= False
        out.append((inside, visible))
    return out


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.h5"


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def encode_image(image: np.ndarray, fmt: str, jpeg_quality: int = 95) -> np.ndarray:
    """Encoded bytes (as a uint8 array) of an RGB or single-channel image."""
    import cv2

    if image.ndim == 3:
        image = image[..., ::-1]  # OpenCV writes BGR
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, buf = cv2.imencode("." + fmt, np.ascontiguousarray(image), params)
    if not ok:
        raise ValueError(f"cannot encode an image of shape {image.shape} as {fmt}")
    return buf.reshape(-1)


def decode_image(data: np.ndarray, color: bool) -> np.ndarray:
    import cv2

    flags = cv2.IMREAD_COLOR if color else cv2.IMREAD_UNCHANGED
    image = cv2.imdecode(np.asarray(data, np.uint8), flags)
    if image is None:
        raise ValueError("undecodable image bytes")
    return np.ascontiguousarray(image[..., ::-1]) if color else image


def write_shard(path: Path, samples: list[dict], attrs: dict, image_format: str = "jpg",
                jpeg_quality: int = 95, keypoints_3d: dict | None = None) -> str:
    """Write ``samples`` (dicts as :func:`pvnet_data.open_dataset` returns them;
    ``mask`` and ``depth`` may also be :class:`Boxed`) to ``path`` atomically;
    returns the file's sha256. The bytes depend only on
    the samples and ``attrs`` (no timestamps), so a shard is reproducible."""
    import h5py

    path = Path(path)
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    n = len(samples)
    n_kp = int(attrs["num_keypoints"])
    try:
        with h5py.File(tmp, "w", libver=("earliest", "v110"), track_order=False) as f:
            for key, value in {"format": SHARD_FORMAT, "format_version": SHARD_FORMAT_VERSION,
                               "count": n, **attrs}.items():
                f.attrs[key] = value
            opts = dict(track_times=False)
            f.create_dataset("index", data=np.array([s["index"] for s in samples], np.int64), **opts)
            f.create_dataset("kind", data=np.array([s["kind"] for s in samples], dtype=h5py.string_dtype()), **opts)
            f.create_dataset("K", data=np.array([s["K"] for s in samples], np.float64).reshape(n, 3, 3), **opts)
            f.create_dataset("size", data=np.array([s["rgb"].shape[:2] for s in samples], np.int32).reshape(n, 2), **opts)
            params = [json.dumps(s.get("params", {}), sort_keys=True) for s in samples]
            f.create_dataset("params", data=np.array(params, dtype=h5py.string_dtype()), **opts)
            vlen = h5py.vlen_dtype(np.uint8)
            rgb = f.create_dataset("rgb", (n,), dtype=vlen, **opts)
            rgb.attrs["format"] = image_format
            masks = f.create_dataset("mask", (n,), dtype=vlen, **opts)
            mask_origin = np.zeros((n, 2), np.int32)
            depth = f.create_group("depth", track_order=False)
            for i, s in enumerate(samples):
                rgb[i] = encode_image(s["rgb"], image_format, jpeg_quality)
                # Mask and depth are stored as a box holding their non-zero pixels.
                mask = _boxed(s["mask"])
                crop = mask.crop.astype(np.uint8) if mask.crop.max(initial=0) < 256 else mask.crop.astype(np.uint16)
                masks[i] = encode_image(crop, "png")
                mask_origin[i] = (mask.x, mask.y)
                if s.get("depth") is not None:
                    d = _boxed(s["depth"])
                    ds = depth.create_dataset(f"{i:06d}", data=np.asarray(d.crop, np.float32), compression="gzip",
                                              compression_opts=1, shuffle=True, **opts)
                    ds.attrs["origin_xy"] = np.array([d.x, d.y], np.int32)
            f.create_dataset("mask_origin", data=mask_origin, **opts)
            inst = [(i, x) for i, s in enumerate(samples) for x in s["instances"]]
            g = f.create_group("instances", track_order=False)
            g.create_dataset("sample", data=np.array([i for i, _ in inst], np.int32), **opts)
            for name, (dtype, shape) in INSTANCE_FIELDS.items():
                shape = (n_kp, 2) if shape is None else shape
                values = np.array([x[name] for _, x in inst], dtype=dtype).reshape((len(inst),) + shape)
                g.create_dataset(name, data=values, **opts)
            flags = [f for s in samples for f in keypoint_flags(s, keypoints_3d or {})]
            for k, name in enumerate(("keypoints_in_image", "keypoints_visible")):
                values = np.array([f[k] for f in flags], dtype=bool).reshape(len(inst), n_kp)
                g.create_dataset(name, data=values, **opts)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return file_sha256(path)


class ShardReader:
    """Random access to the samples of one shard file; opens it lazily and
    reopens it after a fork (DataLoader workers)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._file = None
        self._pid = None
        self._instances = None

    def _open(self):
        import h5py

        if self._file is None or self._pid != os.getpid():
            try:
                self._file = h5py.File(self.path, "r")
            except (OSError, FileNotFoundError) as exc:
                raise DatasetError(self.path, f"cannot open this shard ({exc})") from None
            self._pid = os.getpid()
            self._instances = None
        return self._file

    @property
    def attrs(self) -> dict:
        return dict(self._open().attrs)

    def __len__(self) -> int:
        return int(self._open().attrs["count"])

    def _instance_table(self) -> dict:
        if self._instances is None:
            g = self._open()["instances"]
            self._instances = {k: g[k][()] for k in g.keys()}
        return self._instances

    def instances(self, i: int) -> list[dict]:
        table = self._instance_table()
        rows = np.nonzero(table["sample"] == i)[0]
        out = []
        for r in rows:
            d = {name: table[name][r] for name in INSTANCE_FIELDS}
            for name in ("keypoints_in_image", "keypoints_visible"):
                if name in table:
                    d[name] = table[name][r]
            d["obj_id"] = int(d["obj_id"])
            for k in ("px_count_all", "px_count_visib"):
                d[k] = int(d[k])
            d["visib_fract"] = float(d["visib_fract"])
            out.append(d)
        return out

    def read(self, i: int, prefix: str) -> dict:
        f = self._open()
        try:
            rgb = decode_image(f["rgb"][i], color=True)
            crop = decode_image(f["mask"][i], color=False)
        except ValueError as exc:
            raise DatasetError(self.path, f"sample {i}: {exc}") from None
        mask = np.zeros(rgb.shape[:2], np.uint16)
        x, y = (int(v) for v in f["mask_origin"][i])
        mask[y:y + crop.shape[0], x:x + crop.shape[1]] = crop
        key = f"{i:06d}"
        depth = None
        if key in f["depth"]:
            crop = f["depth"][key]
            x, y = (int(v) for v in crop.attrs["origin_xy"])
            depth = np.zeros(rgb.shape[:2], np.float32)
            depth[y:y + crop.shape[0], x:x + crop.shape[1]] = crop[()]
        index = int(f["index"][i])
        return {
            "id": f"{prefix}/{index:06d}", "index": index,
            "kind": f["kind"][i].decode() if isinstance(f["kind"][i], bytes) else str(f["kind"][i]),
            "rgb": rgb, "depth": depth, "mask": mask, "K": f["K"][i],
            "instances": self.instances(i), "params": json.loads(f["params"][i]),
        }

    def close(self):
        if self._file is not None:
            self._file.close()
            self._file = None
