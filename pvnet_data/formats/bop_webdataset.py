"""BOP-webdataset out: bop_toolkit's streaming layout
(``bop_toolkit_lib/dataset/bop_webdataset.py``), written straight from our
shards, with no file per image on disk.

``OUT/shard-%06d.tar`` of at most ``maxcount`` images each and
``OUT/key_to_shard.json``; beside them ``models/``, ``models_eval/``,
``camera.json`` (and ``camera_{part}.json``) as the BOP export writes them.
Each image is the BOP export's (:func:`pvnet_data.formats.bop_export.bop_image`:
the same K convention, depth scale, ``cam_R_w2c`` of placed scenes, masks by
BOP's rules), keyed ``{scene_id:06d}_{im_id:06d}``, as tar members
``KEY.rgb.jpg`` or ``KEY.rgb.png`` (the shards' own bytes, never encoded
again), ``KEY.depth.png``, ``KEY.camera.json``, ``KEY.gt.json``,
``KEY.gt_info.json``, ``KEY.mask.json``, ``KEY.mask_visib.json`` (uncompressed
column-major RLE per instance, :func:`mask_to_rle`) and, when asked,
``KEY.xyz.npz`` (:func:`xyz_npz_bytes`).

Images are shuffled as bop_toolkit's converter does (its keys, sorted, by
``np.random.RandomState(seed).shuffle``) and cut into shards in that order.
Work is split into chunks of consecutive images of a shard, each made by a
worker process (its own renderer) as the tar members' bytes; the shard is
their concatenation: the same bytes whatever the workers (members have fixed
times, owners and modes).
"""

from __future__ import annotations

import io
import json
import logging
import tarfile
import zipfile
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor, as_completed
from pathlib import Path

import cv2
import numpy as np

from pvnet_data.errors import DatasetError, PvnetDataError
from pvnet_data.formats.bop_export import (bop_image, bop_image_plan, camera_json, check_bop_exportable, load_models,
                                           targets, write_models)
from pvnet_data.formats.common import k_to_file, staged_output
from pvnet_data.progress import progress_bar
from pvnet_data.store.dataset import open_dataset
from pvnet_data.store.files import write_json_atomic

log = logging.getLogger(__name__)

__all__ = ["WDS_FORMAT", "CHUNK_IMAGES", "mask_to_rle", "rle_to_mask", "xyz_npz_bytes", "read_xyz_npz",
           "image_members", "shuffled_shards", "export_bop_webdataset"]

WDS_FORMAT = "bop-webdataset"
#: Images per unit of work: a worker makes this many consecutive images of a shard at a time.
CHUNK_IMAGES = 50
_BLOCK = 512


def mask_to_rle(mask: np.ndarray) -> dict:
    """A mask as bop_toolkit's uncompressed RLE (``pycoco_utils.binary_mask_to_rle``):
    ``{"counts": [...], "size": [H, W]}``, runs over the pixels in column-major
    order, the first run that of zeros (0 when the first pixel is set)."""
    flat = np.asarray(mask).astype(bool).ravel(order="F")
    if flat.size == 0:
        return {"counts": [], "size": list(mask.shape)}
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    counts = np.diff(np.concatenate([[0], change, [flat.size]])).tolist()
    if flat[0]:
        counts.insert(0, 0)
    return {"counts": counts, "size": [int(v) for v in mask.shape]}


def rle_to_mask(rle, shape: tuple[int, int] | None = None, where: str = "RLE") -> np.ndarray:
    """The (H, W) bool mask of an uncompressed RLE (:func:`mask_to_rle`);
    refused, naming ``where``, when it is malformed, its counts do not add up
    to its size, or its size is not ``shape`` (the image's, when given)."""
    if not isinstance(rle, dict) or not isinstance(rle.get("counts"), list) or \
            not isinstance(rle.get("size"), list) or len(rle["size"]) != 2:
        raise ValueError(f"{where}: expected {{'counts': [run lengths], 'size': [H, W]}} (uncompressed RLE)")
    H, W = (int(v) for v in rle["size"])
    if shape is not None and (H, W) != tuple(shape):
        raise ValueError(f"{where}: size {H}x{W} (HxW) differs from the image's {shape[0]}x{shape[1]}")
    counts = np.asarray(rle["counts"], np.int64)
    if np.any(counts < 0) or int(counts.sum()) != H * W:
        raise ValueError(f"{where}: its runs add up to {int(counts.sum())} pixels, its size {H}x{W} has {H * W}")
    values = np.arange(len(counts)) % 2 == 1
    return np.repeat(values, counts).reshape((H, W), order="F")


def _zip_member(zf: zipfile.ZipFile, name: str, array: np.ndarray) -> None:
    info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
    buf = io.BytesIO()
    np.lib.format.write_array(buf, np.ascontiguousarray(array), allow_pickle=False)
    zf.writestr(info, buf.getvalue(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=1)


def xyz_npz_bytes(records: list[dict]) -> bytes:
    """``KEY.xyz.npz``: per instance g (its index in ``gt.json``) GDRNPP's
    object coordinates, ``xyz_crop_{g}`` (float16 (h, w, 3) metres) and
    ``xyxy_{g}`` (int32 [x1, y1, x2, y2], inclusive), as
    :func:`pvnet_data.formats.bop_export.xyz_crop` makes them; read with
    ``np.load``. Fixed zip times, so the bytes are reproducible."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for g, rec in enumerate(records):
            _zip_member(zf, f"xyz_crop_{g}", rec["xyz_crop"])
            _zip_member(zf, f"xyxy_{g}", np.asarray(rec["xyxy"], np.int32))
    return buf.getvalue()


def read_xyz_npz(data: bytes) -> list[dict]:
    """The records of :func:`xyz_npz_bytes`, in instance order."""
    with np.load(io.BytesIO(data)) as z:
        n = sum(1 for k in z.files if k.startswith("xyz_crop_"))
        return [{"xyz_crop": z[f"xyz_crop_{g}"], "xyxy": z[f"xyxy_{g}"].tolist()} for g in range(n)]


def _json(value) -> bytes:
    return json.dumps(value, sort_keys=True).encode()


def _png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise PvnetDataError("cannot encode a depth PNG")
    return data.tobytes()


def image_members(image, rgb: tuple[bytes, str]) -> list[tuple[str, bytes]]:
    """The tar members of one :class:`~pvnet_data.formats.bop_export.BopImage`
    (``rgb``: the shard's own encoded colour image and its format)."""
    key = image.key
    out = [(f"{key}.rgb.{rgb[1]}", rgb[0])]
    if image.depth is not None:
        out.append((f"{key}.depth.png", _png(image.depth)))
    out += [(f"{key}.camera.json", _json(image.camera)), (f"{key}.gt.json", _json(image.gt)),
            (f"{key}.gt_info.json", _json(image.info)),
            (f"{key}.mask.json", _json({str(g): mask_to_rle(m) for g, m in enumerate(image.masks)})),
            (f"{key}.mask_visib.json", _json({str(g): mask_to_rle(m) for g, m in enumerate(image.visible)}))]
    if image.xyz is not None:
        out.append((f"{key}.xyz.npz", xyz_npz_bytes(image.xyz)))
    return out


def _tar_bytes(name: str, data: bytes) -> bytes:
    """One tar member, header and data padded to whole blocks, as ``tarfile``
    writes it (ustar), with time 0, owner root, mode 0644."""
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode, info.uid, info.gid, info.uname, info.gname = len(data), 0, 0o644, 0, 0, "", ""
    pad = (-len(data)) % _BLOCK
    return info.tobuf(tarfile.USTAR_FORMAT, "utf-8", "surrogateescape") + data + b"\0" * pad


def shuffled_shards(keys: list[str], maxcount: int, seed: int) -> list[list[str]]:
    """``keys`` shuffled as bop_toolkit's converter shuffles (sorted first,
    then ``np.random.RandomState(seed).shuffle``), cut into shards of at most
    ``maxcount``."""
    order = sorted(keys)
    np.random.RandomState(seed).shuffle(order)
    return [order[i:i + maxcount] for i in range(0, len(order), maxcount)]


_WORKER: dict = {}


def _worker_init(path: str, renderer_factory, convention: str, xyz: bool) -> None:
    ds = open_dataset(path)
    renderer = renderer_factory()
    _WORKER.update(parts={p: open_dataset(ds.root / p) for p in ds.parts}, renderer=renderer,
                   models=load_models(ds, renderer), convention=convention, xyz=xyz)


def _image_bytes(image, rgb) -> bytes:
    return b"".join(_tar_bytes(name, data) for name, data in image_members(image, rgb))


def _worker_chunk(rows: list, target: str) -> int:
    """Images ``rows`` (``(part, sample, scene_id, im_id)``) as tar member
    bytes into the file ``target``, in order; returns how many. An image's
    members are encoded (depth PNG, RLE, JSON) by a thread while the next one
    is read and rendered (OpenCV's encoder runs without the GIL)."""
    w = _WORKER
    with open(target, "wb") as f, ThreadPoolExecutor(1, thread_name_prefix="pvnet-data-tar") as pool:
        pending = None
        for part, i, scene_id, _ in rows:
            sub = w["parts"][part]
            image = bop_image(sub[i], scene_id, w["renderer"], w["models"], w["convention"], w["xyz"])
            rgb = sub.encoded_rgb(i)
            if pending is not None:
                f.write(pending.result())
            pending = pool.submit(_image_bytes, image, rgb)
        if pending is not None:
            f.write(pending.result())
    return len(rows)


def _run_chunks(path, renderer_factory, convention, xyz, chunks, workers, progress) -> None:
    """Make every chunk ``(rows, target)``: in this process for one worker,
    else in a pool of ``workers`` processes, each with its own renderer."""
    bar = progress_bar(total=sum(len(r) for r, _ in chunks), desc="export bop-webdataset", disable=not progress,
                       unit="img")
    try:
        if workers <= 1:
            _worker_init(str(path), renderer_factory, convention, xyz)
            try:
                for rows, target in chunks:
                    bar.update(_worker_chunk(rows, str(target)))
            finally:
                _WORKER.pop("renderer").close()
                _WORKER.clear()
            return
        from pvnet_data.generation.workers import worker_context

        with ProcessPoolExecutor(workers, mp_context=worker_context(), initializer=_worker_init,
                                 initargs=(str(path), renderer_factory, convention, xyz)) as pool:
            futures = [pool.submit(_worker_chunk, rows, str(target)) for rows, target in chunks]
            try:
                for fut in as_completed(futures):
                    bar.update(fut.result())
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise
    finally:
        bar.close()


def _write_shard(path: Path, parts: list[Path]) -> None:
    """The shard ``path`` from its chunks' member bytes, closed as ``tarfile``
    closes a tar (two zero blocks, then zeros to a whole record); the chunks
    are removed."""
    size = 0
    with open(path, "wb") as out:
        for part in parts:
            data = part.read_bytes()
            out.write(data)
            size += len(data)
            part.unlink()
        size += 2 * _BLOCK
        out.write(b"\0" * (2 * _BLOCK + (-size) % tarfile.RECORDSIZE))


def _write_cameras(ds, tmp: Path, convention: str) -> None:
    """``camera.json`` (the first part's) and ``camera_{part}.json``, as the BOP export writes them."""
    first = None
    for part in ds.parts:
        shards = open_dataset(ds.root / part).shards()
        if not shards or not len(shards[0][2].indices()):
            continue
        reader = shards[0][2]
        (h, w), K = reader.sizes()[0], reader.intrinsics()[0]
        camera = camera_json(k_to_file(K, convention), int(w), int(h))
        write_json_atomic(tmp / f"camera_{part}.json", camera)
        first = first or camera
    if first is not None:
        write_json_atomic(tmp / "camera.json", first)


def export_bop_webdataset(path, out, renderer_factory, split: str = "train", maxcount: int = 1000, seed: int = 0,
                          convention: str = "corner", xyz: bool = False, workers: int = 1,
                          overwrite: bool = False, progress: bool = True) -> Path:
    """Write the data set at ``path`` as BOP-webdataset shards under ``out``
    (module docstring): the images of our BOP export (:func:`pvnet_data.formats.
    bop_export.export_bop`), streamed into tars.

    Args:
        path: a data set folder or part.
        out: the folder to write (staged beside it, then renamed).
        renderer_factory: renders each instance alone (masks, BOP's visibility, ``xyz``).
        split: as the BOP export's: a test split also gets the BOP 19/24 targets beside the shards.
        maxcount: images per shard, at most.
        seed: the shuffle's seed.
        convention: the pixel convention of the written K (``corner``: BOP's, ours + 0.5; ``opencv``).
        xyz: also write each image's object coordinates (``KEY.xyz.npz``) and ``models/fps_points.pkl``.
        workers: processes making the images, each with its own renderer; the bytes do not depend on it.
        overwrite: replace an earlier export of ours in ``out``.
        progress: show a progress bar.
    """
    if int(maxcount) < 1:
        raise PvnetDataError(f"--maxcount: expected a positive number of images per shard, got {maxcount}")
    ds = open_dataset(path)
    check_bop_exportable(ds, xyz)
    plan = bop_image_plan(ds)
    by_key = {f"{scene:06d}_{im:06d}": (part, i, scene, im) for part, i, scene, im in plan}
    if len(by_key) != len(plan):
        raise DatasetError(ds.root, "two images would get the same BOP key (scene_image)")
    shards = shuffled_shards(list(by_key), int(maxcount), int(seed))
    with staged_output(out, overwrite, (ds.root,), format=WDS_FORMAT) as tmp:
        write_models(ds, load_models(ds), tmp, xyz)
        _write_cameras(ds, tmp, convention)
        chunks, pieces = [], []
        for s, keys in enumerate(shards):
            pieces.append([])
            for c in range(0, len(keys), CHUNK_IMAGES):
                target = tmp / f".shard-{s:06d}.chunk-{c // CHUNK_IMAGES:06d}"
                chunks.append(([by_key[k] for k in keys[c:c + CHUNK_IMAGES]], target))
                pieces[-1].append(target)
        _run_chunks(path, renderer_factory, convention, xyz, chunks, max(1, int(workers)), progress)
        for s, parts in enumerate(pieces):
            _write_shard(tmp / f"shard-{s:06d}.tar", parts)
        write_json_atomic(tmp / "key_to_shard.json", {k: s for s, keys in enumerate(shards) for k in keys})
        if split.startswith("test"):
            t19, t24 = targets(_scene_objects(ds, plan))
            write_json_atomic(tmp / "test_targets_bop19.json", t19)
            write_json_atomic(tmp / "test_targets_bop24.json", t24)
    return Path(out)


def _scene_objects(ds, plan) -> dict:
    """scene_id -> {im_id: [{"obj_id"}, ...]} of every planned image, from
    the shards' instance tables (no image decoded): what the targets need."""
    ids: dict = {}
    for part in ds.parts:
        for _, start, reader in open_dataset(ds.root / part).shards():
            table = reader.instance_table()
            for j in range(len(reader)):
                ids[(part, start + j)] = [{"obj_id": int(o)} for o in table["obj_id"][table["sample"] == j]]
    out: dict = {}
    for part, i, scene, im in plan:
        out.setdefault(scene, {})[str(im)] = ids[(part, i)]
    return out
