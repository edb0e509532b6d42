"""What the real-data formats share: import settings, strict readers that
name the file and the entry of every malformed input, the unit guard, the
base of the importers' worker contexts, and the exports' staged folder and
image writer."""

from __future__ import annotations

import json
import logging
import os
import re
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from pvnet_data.assets.models import load_model
from pvnet_data.errors import DatasetError
from pvnet_data.generation.annotations import add_keypoint_flags, instance_annotation, model_keypoints
from pvnet_data.generation.tiles import whole_silhouette
from pvnet_data.placed import Placed
from pvnet_data.store.images import decode_image_file, read_image_file
from pvnet_data.store.outputs import staged_output
from pvnet_data.store.sample import Sample

__all__ = ["ImportSettings", "SPLIT_AUTO", "SPLIT_NAME", "split_hint", "auto_split", "read_json", "json_field",
           "read_image", "read_color_image", "plain_rgb_format", "resolve_image_format", "check_units", "load_checked",
           "RealContext", "PIXEL_CONVENTIONS", "k_from_file", "k_to_file", "staged_output", "write_image",
           "ImageWriter"]

#: Where a file format puts the centre of pixel (u, v), for its K:
#: ``opencv`` at (u, v), as pvnet-data and OpenCV do; ``corner`` at
#: (u + 0.5, v + 0.5), the principal point being measured from the top-left
#: corner of the first pixel, as BOP's renderers and BlenderProc do.
PIXEL_CONVENTIONS = ("corner", "opencv")

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ImportSettings:
    """What ``pvnet-data import`` was asked for (picklable: workers get it)."""

    layout: str  # bop, bop-webdataset, linemod, custom
    source: Path
    out: Path
    split: str = "auto"  # a split name, or SPLIT_AUTO: the one the source has (resolved_settings)
    scenes: tuple = ()
    objects: tuple = ()
    classes: tuple = ()  # linemod: class folders to import (default: all)
    shard_size: int = 256
    image_format: str = "auto"  # png, jpg, or auto (resolve_image_format)
    keypoints: int = 8
    pixel_convention: str = "corner"  # bop: where its K puts pixel centres (PIXEL_CONVENTIONS)
    models: str | None = None  # bop-webdataset: the folder holding models/ (default: beside the shards, or above)

    def to_dict(self) -> dict:
        return {"layout": self.layout, "source": str(self.source), "split": self.split, "scenes": list(self.scenes),
                "objects": list(self.objects), "classes": list(self.classes), "shard_size": self.shard_size,
                "image_format": self.image_format, "keypoints": self.keypoints,
                "pixel_convention": self.pixel_convention, **({"models": self.models} if self.models else {})}


#: ``--split auto`` (the import's default): the one split the source has; an
#: error names them when it has several (:func:`auto_split`).
SPLIT_AUTO = "auto"
#: What the imports take for a split's name: ``train``, ``val``, ``test`` and
#: their variants (``train_pbr``, ``test_primesense``, ``test-all``).
SPLIT_NAME = re.compile(r"(train|val|test)([_-]\w+)?")


def split_hint(found) -> str:
    """The splits a source has, as a missing or ambiguous split's error names
    them: ``train (use --split train)``."""
    found = list(found)
    if not found:
        return "none"
    return f"{', '.join(found)} (use {' or '.join(f'--split {s}' for s in found)})"


def auto_split(where: Path, what: str, found, split_is: str) -> str:
    """``--split auto``: the one split in ``found`` (the splits ``what``, such
    as "BOP data set", has at ``where``; ``split_is`` says what one looks like
    there); refuses none or several, naming them."""
    found = sorted(found)
    if len(found) == 1:
        log.info("%s: --split auto: importing %s, the only split of this %s", where, found[0], what)
        return found[0]
    if not found:
        raise DatasetError(where, f"no split to import: no {split_is} here (expected a {what})")
    raise DatasetError(where, f"this {what} has {len(found)} splits: {split_hint(found)}; --split auto (the "
                              "default) takes a split only when it is the only one")


def read_json(path: Path):
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise DatasetError(path, "file not found") from None
    except json.JSONDecodeError as exc:
        raise DatasetError(path, f"not valid JSON (line {exc.lineno}: {exc.msg})") from None


def json_field(path: Path, table: dict, key: str, field_name: str, shape: tuple | None = None):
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


def read_image(path: Path, color: bool):
    img = read_image_file(path, cv2.IMREAD_COLOR if color else cv2.IMREAD_UNCHANGED)
    if color:
        return np.ascontiguousarray(img[..., ::-1])
    return img


def read_color_image(path: Path, store_as: str | None = None) -> tuple[np.ndarray, tuple[np.ndarray, str] | None]:
    """A colour image file as RGB, with its bytes and format where a shard may
    store them as they are: ``(rgb, (bytes, 'png' or 'jpg'))``, or
    ``(rgb, None)`` for files that are not plain 8-bit RGB (:func:`plain_rgb_format`)
    or, given ``store_as`` (the shards' format), not in that format.

    The pixels are the file's own grid: an EXIF orientation is ignored, as
    the annotation tools (PIL, imageio) and the masks beside the file ignore
    it. A plain file has none, and the shards' reader decodes its bytes to
    these very pixels, so storing them loses nothing and encodes nothing."""
    try:
        data = np.fromfile(path, np.uint8)
    except OSError:
        raise DatasetError(path, "cannot read this image (missing, or not a png/jpg)") from None
    image = decode_image_file(data, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION, path)
    fmt = plain_rgb_format(data.tobytes())
    keep = fmt is not None and store_as in (None, fmt)
    return np.ascontiguousarray(image[..., ::-1]), ((data, fmt) if keep else None)


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def plain_rgb_format(data: bytes) -> str | None:
    """``png`` or ``jpg`` when the file's headers say 8-bit, three-channel
    colour with no EXIF block anywhere a decoder looks for one (which could
    rotate it on decoding): every PNG chunk up to ``IEND``, every JPEG segment
    up to the first scan; else None (grey, 16-bit, CMYK, palette or alpha
    images, EXIF, truncated files, other formats)."""
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        if len(data) < 33 or data[12:16] != b"IHDR" or data[24] != 8 or data[25] != 2:
            return None
        pos = 8
        while pos + 8 <= len(data):
            length, kind = int.from_bytes(data[pos:pos + 4], "big"), data[pos + 4:pos + 8]
            if kind == b"eXIf":
                return None
            if kind == b"IEND":
                return "png"
            pos += 12 + length
        return None
    if not data.startswith(b"\xff\xd8"):
        return None
    pos, frame_ok = 2, None
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # markers without a length
            pos += 2
            continue
        length = int.from_bytes(data[pos + 2:pos + 4], "big")
        if marker == 0xE1 and data[pos + 4:pos + 8] == b"Exif":
            return None
        if marker in _JPEG_SOF:
            frame_ok = len(data) > pos + 9 and data[pos + 4] == 8 and data[pos + 9] == 3
        if marker == 0xDA:  # the first scan: the headers end here
            return "jpg" if frame_ok else None
        pos += 2 + length
    return None


def resolve_image_format(image_format: str, suffixes) -> str:
    """``auto``: ``jpg`` when every colour image to import is a JPEG file (by
    its suffix), so that their bytes are stored as they are; else ``png``
    (lossless). Other values are returned as they are."""
    if image_format != "auto":
        return image_format
    suffixes = {s.lower() for s in suffixes}
    return "jpg" if suffixes and suffixes <= {".jpg", ".jpeg"} else "png"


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


def load_checked(path: Path, units: str, obj_id: int, name: str, keypoints: int, symmetric: bool):
    model = load_model(path, units, obj_id, name, keypoint_count=keypoints, symmetric=symmetric)
    warning = check_units(path, model.info.diameter, units)
    if warning:
        log.warning(warning)
    return model


class RealContext:
    """What both importers share: their models and a renderer, made on first
    use, for whole silhouettes the layout does not give."""

    models: dict
    _factory = None
    renderer = None

    def whole(self, obj_id, R, t, K):
        if self.renderer is None:
            self.renderer = self._factory()
            for oid, model in self.models.items():
                self.renderer.add_object(oid, model.mesh)
        return whole_silhouette(self.renderer, self.models[obj_id], R, t, K)

    def add_instance(self, mask: np.ndarray, instances: list, obj_id: int, R, t, K, visible: np.ndarray,
                     whole: tuple | None = None) -> int:
        """Add one annotated instance of a BOP image to its instance ``mask``
        and ``instances``; returns the pixels its ``visible`` mask shares with
        the earlier instances' (a pixel two masks claim stays with the earlier,
        in gt order). ``whole``: ``(px_count_all, bbox_obj)`` as the layout
        gives them, else measured on the object's own silhouette."""
        overlap = int(np.count_nonzero(visible & (mask != 0)))
        visible &= mask == 0
        mask[visible] = len(instances) + 1
        if whole is None:
            sil = self.whole(obj_id, R, t, K)
            whole = (sil.count, sil.bbox()) if sil is not None else (0, [-1, -1, -1, -1])
        px_all = max(int(whole[0]), int(visible.sum()))
        instances.append(instance_annotation(obj_id, R, t, K, self.models[obj_id].info.keypoints_3d, visible,
                                             px_all, [int(v) for v in whole[1]]))
        return overlap

    def sample(self, index: int, rgb, encoded, depth, mask, K, instances, params) -> Sample:
        """An imported image as a finished sample: full-frame ``mask`` and
        ``depth`` (or None) placed as the boxes of their non-zero pixels, the
        keypoint flags set."""
        sample = Sample(index, "real", rgb, K, Placed.tight(mask), None if depth is None else Placed.tight(depth),
                        instances, params, rgb_encoded=encoded)
        return add_keypoint_flags(sample, model_keypoints(self.models.values()))



def k_to_file(K, convention: str) -> np.ndarray:
    """Our K (pixel centres at integers) as a format of ``convention`` writes it."""
    K = np.array(K, np.float64)
    if convention == "corner":
        K[0, 2] += 0.5
        K[1, 2] += 0.5
    elif convention != "opencv":
        raise ValueError(f"unknown pixel convention {convention!r}; expected one of {PIXEL_CONVENTIONS}")
    return K


def k_from_file(K, convention: str) -> np.ndarray:
    """A K read from a format of ``convention``, as ours (pixel centres at integers)."""
    K = np.array(K, np.float64)
    if convention == "corner":
        K[0, 2] -= 0.5
        K[1, 2] -= 0.5
    elif convention != "opencv":
        raise ValueError(f"unknown pixel convention {convention!r}; expected one of {PIXEL_CONVENTIONS}")
    return K


def write_image(path: Path, image: np.ndarray, params: tuple = ()) -> None:
    """``cv2.imwrite`` that raises, naming the file, where OpenCV only returns
    False (a full disk, a missing folder, an unknown extension)."""
    try:
        ok = cv2.imwrite(str(path), image, list(params))
    except cv2.error as e:
        raise DatasetError(path, f"cannot be written: {e}") from None
    if not ok:
        raise DatasetError(path, "cannot be written (is the disk full or the folder gone?)")


class ImageWriter:
    """Image files of an export written by a few threads: OpenCV's encoders run
    without the GIL, so PNG and JPEG encoding overlaps the caller's decoding
    and rendering. Each write is checked (:func:`write_image`); the first error
    is raised by the next :meth:`write` or by :meth:`close`, which waits for
    them all. At most ``pending`` writes wait at a time, so memory stays
    bounded. The caller must not change an image after handing it over."""

    def __init__(self, threads: int | None = None, pending: int = 64):
        self._pool = ThreadPoolExecutor(max_workers=threads or min(4, os.cpu_count() or 1),
                                        thread_name_prefix="pvnet-data-write")
        self._pending: deque = deque()
        self._limit = max(1, int(pending))

    def write(self, path: Path, image: np.ndarray, params: tuple = ()) -> None:
        self._pending.append(self._pool.submit(write_image, path, image, params))
        while len(self._pending) > self._limit or (self._pending and self._pending[0].done()):
            self._pending.popleft().result()

    def close(self) -> None:
        try:
            while self._pending:
                self._pending.popleft().result()
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "ImageWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:  # an error already: wait for the threads, drop what they say
            self._pool.shutdown(wait=True, cancel_futures=True)
