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
from pathlib import Path

import cv2
import h5py
import numpy as np

from pvnet_data.errors import DatasetError
from pvnet_data.placed import Placed
from pvnet_data.store.files import atomic_path, file_sha256
from pvnet_data.store.sample import Instance, Sample

__all__ = ["SHARD_FORMAT", "SHARD_FORMAT_VERSION", "INSTANCE_FIELDS", "FLAG_FIELDS", "KEYPOINT_ROWS", "keypoint_rows",
           "shard_name", "encode_image",
           "decode_image", "write_shard", "read_shard_attrs", "ShardReader"]

SHARD_FORMAT = "pvnet-data/shard"
#: 2: boxes as BOP defines them (w = x_max - x_min); 1: w counted pixels (read, converted).
SHARD_FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
INSTANCE_FIELDS = {  # name: (dtype, trailing shape or None for per-keypoint)
    "obj_id": ("i4", ()), "R": ("f8", (3, 3)), "t": ("f8", (3,)), "K": ("f8", (3, 3)),
    "keypoints_2d": ("f8", None), "visib_fract": ("f8", ()), "px_count_all": ("i8", ()),
    "px_count_visib": ("i8", ()), "bbox_obj": ("i4", (4,)), "bbox_visib": ("i4", (4,)),
}
#: Per-keypoint flags of each instance, (K+1,) bool (see generation.annotations.keypoint_flags).
FLAG_FIELDS = ("keypoints_in_image", "keypoints_visible")


#: The shard attribute holding the rows of each keypoint table: K + 1 (the K
#: FPS keypoints and the centre). Its stored name is ``num_keypoints`` (format
#: 2, kept so that shards keep their bytes), which everywhere else in the
#: library, the manifest and the spec means K: read and write it through
#: :func:`keypoint_rows` and this name only.
KEYPOINT_ROWS = "num_keypoints"


def keypoint_rows(attrs: dict) -> int:
    """The rows of each keypoint table of a shard with ``attrs``: K + 1."""
    return int(attrs[KEYPOINT_ROWS])


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.h5"


def encode_image(image: np.ndarray, fmt: str, jpeg_quality: int = 95) -> np.ndarray:
    """Encoded bytes (as a uint8 array) of an RGB or single-channel image."""
    if image.ndim == 3:
        image = image[..., ::-1]  # OpenCV writes BGR
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, buf = cv2.imencode("." + fmt, np.ascontiguousarray(image), params)
    if not ok:
        raise ValueError(f"cannot encode an image of shape {image.shape} as {fmt}")
    return buf.reshape(-1)


def decode_image(data: np.ndarray, color: bool, bgr: bool = False) -> np.ndarray:
    """Decoded image bytes: colour in RGB order (BGR, OpenCV's own, when ``bgr``),
    or single-channel as stored."""
    # An EXIF orientation is ignored: the pixels are the file's own grid, as its masks and K are.
    flags = (cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION) if color else cv2.IMREAD_UNCHANGED
    image = cv2.imdecode(np.asarray(data, np.uint8), flags)
    if image is None:
        raise ValueError("undecodable image bytes")
    return np.ascontiguousarray(image[..., ::-1]) if color and not bgr else image


_OPTS = dict(track_times=False)  # no timestamps: the same samples give the same bytes


def _write_images(f, samples: list[Sample], image_format: str, jpeg_quality: int) -> list:
    """The per-sample datasets: index, kind, K, size, params, rgb, boxed mask and
    depth. Returns the HDF5 objects it leaves open (see :func:`write_shard`)."""
    n = len(samples)
    f.create_dataset("index", data=np.array([s.index for s in samples], np.int64), **_OPTS)
    f.create_dataset("kind", data=np.array([s.kind for s in samples], dtype=h5py.string_dtype()), **_OPTS)
    f.create_dataset("K", data=np.array([s.K for s in samples], np.float64).reshape(n, 3, 3), **_OPTS)
    f.create_dataset("size", data=np.array([s.rgb.shape[:2] for s in samples], np.int32).reshape(n, 2), **_OPTS)
    params = [json.dumps(s.params, sort_keys=True) for s in samples]
    f.create_dataset("params", data=np.array(params, dtype=h5py.string_dtype()), **_OPTS)
    vlen = h5py.vlen_dtype(np.uint8)
    rgb = f.create_dataset("rgb", (n,), dtype=vlen, **_OPTS)
    rgb.attrs["format"] = image_format
    masks = f.create_dataset("mask", (n,), dtype=vlen, **_OPTS)
    mask_origin = np.zeros((n, 2), np.int32)
    depth = f.create_group("depth", track_order=False)
    ds = None
    for i, s in enumerate(samples):
        given = s.rgb_encoded  # (bytes, format) of a file that decodes to s.rgb (imports)
        rgb[i] = given[0] if given is not None and given[1] == image_format else \
            encode_image(s.rgb, image_format, jpeg_quality)
        # Mask and depth are stored as the boxes the sample places them in.
        mask = s.mask
        crop = mask.crop.astype(np.uint8) if mask.crop.max(initial=0) < 256 else mask.crop.astype(np.uint16)
        masks[i] = encode_image(crop, "png")
        mask_origin[i] = (mask.x, mask.y)
        if s.depth is not None:
            d = s.depth
            ds = depth.create_dataset(f"{i:06d}", data=np.asarray(d.crop, np.float32), compression="gzip",
                                      compression_opts=1, shuffle=True, **_OPTS)
            ds.attrs["origin_xy"] = np.array([d.x, d.y], np.int32)
    f.create_dataset("mask_origin", data=mask_origin, **_OPTS)
    return [rgb, masks, depth, ds]


def _write_instances(f, samples: list[Sample], keypoint_rows: int):
    """The ``instances/`` table: one row per instance, in sample order; returns
    the group, left open (see :func:`write_shard`)."""
    inst = [(i, x) for i, s in enumerate(samples) for x in s.instances]
    unflagged = [s.index for i, s in enumerate(samples) for x in s.instances if not x.flagged]
    if unflagged:
        raise ValueError(f"samples {unflagged[:5]}: instances without keypoint flags (the part must set them: "
                         "generation.annotations.add_keypoint_flags)")
    g = f.create_group("instances", track_order=False)
    g.create_dataset("sample", data=np.array([i for i, _ in inst], np.int32), **_OPTS)
    for name, (dtype, shape) in INSTANCE_FIELDS.items():
        shape = (keypoint_rows, 2) if shape is None else shape
        values = np.array([getattr(x, name) for _, x in inst], dtype=dtype).reshape((len(inst),) + shape)
        g.create_dataset(name, data=values, **_OPTS)
    for name in FLAG_FIELDS:
        values = np.array([getattr(x, name) for _, x in inst], dtype=bool).reshape(len(inst), keypoint_rows)
        g.create_dataset(name, data=values, **_OPTS)
    return g


def write_shard(path: Path, samples: list[Sample], attrs: dict, image_format: str = "jpg",
                jpeg_quality: int = 95) -> str:
    """Write ``samples`` to the shard file ``path`` atomically; returns its sha256.

    Args:
        path: the shard file, ``PART/`` + :func:`shard_name` of its number.
        samples: finished :class:`~pvnet_data.store.sample.Sample` s, each
            instance with its keypoint flags; mask and depth are stored as the
            boxes they are placed in.
        attrs: the shard's attributes (``part``, ``spec_hash``, ``num_keypoints``:
            the rows of each keypoint table, :func:`keypoint_rows`, ...).
        image_format: ``jpg`` or ``png`` for the colour images.
        jpeg_quality: JPEG quality.

    Returns:
        The file's sha256. The bytes depend only on the samples and ``attrs`` (no
        timestamps), so a shard is reproducible.
    """
    path = Path(path)
    # The shard is built in memory and written with plain file I/O: a full disk is
    # then an OSError here, where HDF5 writing to the disk itself can crash the
    # process. The bytes are the same as those HDF5 writes to a file.
    f = h5py.File(path.name, "w", libver=("earliest", "v110"), track_order=False, driver="core",
                  backing_store=False)
    try:
        for key, value in {"format": SHARD_FORMAT, "format_version": SHARD_FORMAT_VERSION,
                           "count": len(samples), **attrs}.items():
            f.attrs[key] = value
        # HDF5 lays the file out differently when objects are closed earlier, so the
        # objects that shard format 2 always held open until the image was taken
        # stay open here too: the bytes are those of every shard made before.
        still_open = _write_images(f, samples, image_format, jpeg_quality)
        still_open.append(_write_instances(f, samples, int(attrs[KEYPOINT_ROWS])))
        f.flush()
        image = f.id.get_file_image()
        del still_open
    finally:
        f.close()
    with atomic_path(path) as tmp:
        tmp.write_bytes(image)
    return hashlib.sha256(image).hexdigest()


def read_shard_attrs(path: str | Path) -> dict | None:
    """The attributes of the shard file at ``path``; None when it cannot be read
    as a shard (damaged, truncated, not HDF5)."""
    try:
        with h5py.File(path, "r") as f:
            return dict(f.attrs)
    except OSError:
        return None


class ShardReader:
    """Random access to the samples of one shard file; opens it lazily and
    reopens it after a fork (DataLoader workers).

    Given the shard's ``sha256`` (the manifest's), the reader checks the whole
    file against it before the first read, once per reader (a fork keeps the
    result): a damaged shard is a :class:`~pvnet_data.errors.DatasetError`
    naming it, never data read quietly. The cost is in ``docs/benchmarks.md``.
    """

    def __init__(self, path: Path, sha256: str | None = None):
        self.path = Path(path)
        self.sha256 = sha256
        self._checked = sha256 is None
        self._file = None
        self._pid = None
        self._instances = self._columns = None
        self._handles: dict = {}

    def check(self) -> None:
        """Compare the file with its checksum (once); raise if it differs or is missing."""
        if self._checked:
            return
        try:
            actual = file_sha256(self.path)
        except OSError as exc:
            raise DatasetError(self.path, f"cannot read this shard ({exc.strerror or exc}); rerun the command that "
                                          "made the data set: it makes missing shards again") from None
        if actual != self.sha256:
            raise DatasetError(self.path, f"this shard is damaged: its sha256 is {actual[:16]}..., the manifest "
                                          f"records {self.sha256[:16]}...; rerun the command that made the data "
                                          "set: it makes damaged shards again")
        self._checked = True

    def _open(self):
        if self._file is None or self._pid != os.getpid():
            self.check()
            try:
                self._file = h5py.File(self.path, "r")
            except (OSError, FileNotFoundError) as exc:
                raise DatasetError(self.path, f"cannot open this shard ({exc})") from None
            version = self._file.attrs.get("format_version")
            if version is None or int(version) not in READABLE_VERSIONS:
                shown = version.item() if isinstance(version, np.generic) else version  # 99, not np.int64(99)
                raise DatasetError(self.path, f"format_version: expected one of {READABLE_VERSIONS}, got {shown!r} "
                                              "(made by a newer pvnet-data?)")
            self._pid = os.getpid()
            self._instances = self._columns = None
            self._handles = {}
        return self._file

    def _handle(self, name: str):
        """The file's dataset or group ``name``, looked up once: a lookup costs
        several times the read of one sample's bytes."""
        f = self._open()
        handle = self._handles.get(name)
        if handle is None:
            handle = self._handles[name] = f[name]
        return handle

    @property
    def attrs(self) -> dict:
        return dict(self._open().attrs)

    def __len__(self) -> int:
        return int(self._open().attrs["count"])

    def instance_table(self) -> dict:
        """The shard's instance annotations as arrays (``sample`` is the index of
        each instance's sample in this shard)."""
        if self._instances is None:
            f = self._open()
            g = f["instances"]
            table = {k: g[k][()] for k in g.keys()}
            if int(f.attrs.get("format_version", SHARD_FORMAT_VERSION)) == 1:
                for name in ("bbox_obj", "bbox_visib"):  # version 1 counted pixels: w = x_max - x_min + 1
                    box = table[name].copy()
                    some = box[:, 2] > 0
                    box[some, 2:] -= 1
                    table[name] = box
            self._instances = table
        return self._instances

    def intrinsics(self) -> np.ndarray:
        """(n, 3, 3): each sample's K."""
        return self._open()["K"][()]

    def indices(self) -> np.ndarray:
        """(n,): each sample's index in its part."""
        return self._open()["index"][()]

    def sizes(self) -> np.ndarray:
        """(n, 2) int: each sample's image (height, width)."""
        return self._open()["size"][()]

    def kinds(self) -> list[str]:
        return [k.decode() if isinstance(k, bytes) else str(k) for k in self._open()["kind"][()]]

    def params(self) -> list[dict]:
        """How each sample was made (its ``params``)."""
        return [json.loads(p) for p in self._open()["params"][()]]

    def instance_rows(self, i: int) -> list[Instance]:
        """Sample ``i``'s instances, typed."""
        table = self.instance_table()
        out = []
        for r in np.nonzero(table["sample"] == i)[0]:
            d = {name: table[name][r] for name in INSTANCE_FIELDS}
            for name in FLAG_FIELDS:
                if name in table:
                    d[name] = table[name][r]
            d["obj_id"] = int(d["obj_id"])
            for k in ("px_count_all", "px_count_visib"):
                d[k] = int(d[k])
            d["visib_fract"] = float(d["visib_fract"])
            out.append(Instance(**d))
        return out

    def instances(self, i: int) -> list[dict]:
        """Sample ``i``'s instances, as the user's dicts (:meth:`Instance.as_dict`)."""
        return [inst.as_dict() for inst in self.instance_rows(i)]

    def encoded_rgb(self, i: int) -> tuple[bytes, str]:
        """Sample ``i``'s colour image as stored: its encoded bytes and format (jpg or png)."""
        rgb = self._handle("rgb")
        return bytes(np.asarray(rgb[i], np.uint8)), str(rgb.attrs.get("format", "jpg"))

    def _decoded(self, i: int, dataset: str, color: bool, bgr: bool = False) -> np.ndarray:
        try:
            return decode_image(self._handle(dataset)[i], color=color, bgr=bgr)
        except ValueError as exc:
            raise DatasetError(self.path, f"sample {i}: {exc}") from None

    def _mask_box(self, i: int) -> tuple[np.ndarray, int, int]:
        """Sample ``i``'s mask crop as stored and its top-left pixel (x, y)."""
        crop = self._decoded(i, "mask", color=False)
        x, y = (int(v) for v in self._sample_columns()["mask_origin"][i])
        return crop, x, y

    def read_boxed(self, i: int, bgr: bool = False) -> tuple[np.ndarray, np.ndarray, tuple[int, int], list[dict]]:
        """Sample ``i`` as stored, for readers that crop it anyway: ``(image, mask
        crop, (x, y) of the crop in the image, instances)``; the image in OpenCV's
        BGR order when ``bgr`` (no channel swap), else RGB."""
        image = self._decoded(i, "rgb", color=True, bgr=bgr)
        crop, x, y = self._mask_box(i)
        return image, crop, (x, y), self.instances(i)

    def read_mask(self, i: int) -> tuple[Placed, list[dict]]:
        """Sample ``i``'s instance mask, as the box it is stored as (placed in its
        image's size), and its instances, without decoding the colour image or
        reading the depth: for writers that need the masks alone."""
        crop, x, y = self._mask_box(i)
        height, width = (int(v) for v in self._sample_columns()["size"][i])
        return Placed(crop, x, y, (height, width)), self.instances(i)

    def read_sample(self, i: int, bgr: bool = False) -> Sample:
        """Sample ``i`` as it was written: a :class:`~pvnet_data.store.sample.Sample`
        (``rgb`` in BGR order when ``bgr``)."""
        image = self._decoded(i, "rgb", color=True, bgr=bgr)
        crop, x, y = self._mask_box(i)
        shape = image.shape[:2]
        columns = self._sample_columns()
        key = f"{i:06d}"
        depth = None
        if key in columns["depth_keys"]:
            stored = self._handle("depth")[key]
            dx, dy = (int(v) for v in stored.attrs["origin_xy"])
            depth = Placed(stored[()], dx, dy, shape)
        return Sample(int(columns["index"][i]), columns["kind"][i], image, columns["K"][i].copy(),
                      Placed(crop, x, y, shape), depth, self.instance_rows(i), json.loads(columns["params"][i]))

    def read_placed(self, i: int, prefix: str, bgr: bool = False) -> dict:
        """Sample ``i`` as :meth:`read` gives it, but with ``mask`` and ``depth``
        as the :class:`~pvnet_data.placed.Placed` boxes they are stored as (not
        whole frames) and ``rgb`` in BGR order when ``bgr``: for readers that
        crop anyway."""
        sample = self.read_sample(i, bgr)
        return sample.as_dict(f"{prefix}/{sample.index:06d}")

    def _sample_columns(self) -> dict:
        """The per-sample columns a read needs (index, kind, K, size, mask
        origin, params as stored, the samples with depth), read once per shard: one HDF5 element read
        costs more than a whole small column."""
        if self._columns is None:
            f = self._open()
            self._columns = {"index": self.indices(), "kind": self.kinds(), "K": self.intrinsics(),
                             "size": self.sizes(), "mask_origin": f["mask_origin"][()], "params": f["params"][()],
                             "depth_keys": set(f["depth"].keys())}
        return self._columns

    def read(self, i: int, prefix: str) -> dict:
        """Sample ``i`` as the user's dict (:meth:`Sample.as_dict`), mask and depth as whole frames."""
        return Sample.full_frames(self.read_placed(i, prefix))

    def close(self):
        self._handles = {}
        if self._file is not None:
            self._file.close()
            self._file = None
