"""The data set on disk, read: ``open_dataset`` and :class:`Dataset`.

``open_dataset(path)`` takes a data set folder (all of its parts) or one part
folder (``out/demo/renders``) and returns a :class:`Dataset`: a sequence of
sample dicts, with ``.objects`` holding each object's model info.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pvnet_data.errors import DatasetError
from pvnet_data.store.manifest import MANIFEST, Manifest, read_manifest
from pvnet_data.store.shards import ShardReader

ARRAY_FIELDS = ("bbox_min", "bbox_size", "corners_3d", "center_3d", "keypoints_3d")

__all__ = ["Dataset", "open_dataset", "dataset_root", "objects_from_manifest"]


def objects_from_manifest(root: Path, manifest: Manifest) -> dict[int, dict]:
    """Each object's model info by id, arrays as numpy, with ``model_path``."""
    objects = {}
    for o in manifest.objects:
        info = {k: (np.asarray(v, np.float64) if k in ARRAY_FIELDS else v) for k, v in o.items()}
        if "model_file" in info:
            info["model_path"] = str(Path(root) / info["model_file"])
        objects[int(o["obj_id"])] = info
    return objects


class Dataset(Sequence):
    """Samples of one or more parts of a data set, in part order then index order.

    Each item is a dict: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32
    metres or None, ``mask`` (H, W) uint16 (0 background, i+1 for the i-th
    instance's visible pixels), ``K`` (3, 3), ``kind``, ``id``, ``index``,
    ``params`` (how it was made), ``scene_camera`` (a view of a placed scene:
    its :class:`~pvnet_data.store.sample.SceneCamera`, else None) and
    ``instances`` (per instance ``obj_id``,
    ``R``, ``t``, ``K``, ``keypoints_2d``, ``visib_fract``, ``px_count_all``,
    ``px_count_visib``, ``bbox_obj``, ``bbox_visib``).
    """

    def __init__(self, root: Path, parts: list[str], allow_incomplete: bool = False, verify: bool = True):
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.objects = objects_from_manifest(self.root, self.manifest)
        self.parts = list(parts)
        self._readers: list[tuple[str, "ShardReader"]] = []
        self._starts: list[int] = []
        total = 0
        for part in self.parts:
            entry = self.manifest.parts.get(part)
            if entry is None:
                raise DatasetError(self.root, f"no part {part!r}; it has {sorted(self.manifest.parts)}")
            if not entry.complete and not allow_incomplete:
                raise DatasetError(self.root / part, "this part is incomplete (an interrupted run?); rerun the "
                                   "command that made it to finish, or pass allow_incomplete=True")
            for shard in entry.shards:
                self._starts.append(total)
                self._readers.append((part, ShardReader(self.root / shard.file, shard.sha256 if verify else None)))
                total += shard.count
        self._len = total

    def __len__(self) -> int:
        return self._len

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        part, reader, j = self._locate(i)
        return reader.read(j, part)

    def _locate(self, i: int) -> tuple[str, ShardReader, int]:
        i = int(i)
        if i < 0:
            i += self._len
        if not 0 <= i < self._len:
            raise IndexError(f"sample {i} out of range for a data set of {self._len}")
        k = bisect.bisect_right(self._starts, i) - 1
        part, reader = self._readers[k]
        return part, reader, i - self._starts[k]

    def sample_ids(self) -> list[str]:
        """Every sample's id (``part/index``), in order, without decoding images."""
        return [f"{part}/{int(index):06d}" for part, _, reader in self.shards() for index in reader.indices()]

    def read_boxed(self, i: int, bgr: bool = False):
        """Sample ``i`` as stored: ``(image, mask crop, (x, y), instances)`` (see
        :meth:`pvnet_data.store.shards.ShardReader.read_boxed`)."""
        _, reader, j = self._locate(i)
        return reader.read_boxed(j, bgr)

    def read_placed(self, i: int, bgr: bool = False) -> dict:
        """Sample ``i`` with its mask and depth as the boxes they are stored as
        (see :meth:`pvnet_data.store.shards.ShardReader.read_placed`)."""
        part, reader, j = self._locate(i)
        return reader.read_placed(j, part, bgr)

    def read_mask(self, i: int):
        """Sample ``i``'s instance mask (a :class:`~pvnet_data.placed.Placed` box
        in its image's size) and instances, without decoding its images (see
        :meth:`pvnet_data.store.shards.ShardReader.read_mask`)."""
        _, reader, j = self._locate(i)
        return reader.read_mask(j)

    def encoded_rgb(self, i: int) -> tuple[bytes, str]:
        """Sample ``i``'s colour image as stored (encoded bytes and 'jpg' or 'png'),
        for writers that copy it without decoding and encoding it again."""
        _, reader, j = self._locate(i)
        return reader.encoded_rgb(j)

    def shards(self) -> list[tuple[str, int, ShardReader]]:
        """``(part, first sample, reader)`` of every shard, in order."""
        return [(part, start, reader) for start, (part, reader) in zip(self._starts, self._readers)]

    def instance_table(self) -> dict:
        """Every instance's annotations as arrays, read from the shards' tables
        without decoding any image: the fields of ``instances`` (keypoint flags
        where stored) and ``sample``, the data-set-wide index of its sample."""
        cols: dict[str, list] = {}
        for _, start, reader in self.shards():
            for k, v in reader.instance_table().items():
                cols.setdefault(k, []).append(v + start if k == "sample" else v)
        return {k: np.concatenate(v) for k, v in cols.items()}

    def instance_index(self) -> list[tuple[int, int, int, float]]:
        """``(sample, instance, obj_id, visib_fract)`` for every instance (its
        number within its sample), from :meth:`instance_table`."""
        table = self.instance_table()
        if not table:
            return []
        sample = table["sample"]  # rows come in sample order: an instance's number is its row less its sample's first
        number = np.arange(len(sample)) - np.searchsorted(sample, sample, side="left")
        return [(int(s), int(k), int(o), float(v))
                for s, k, o, v in zip(sample, number, table["obj_id"], table["visib_fract"])]

    @property
    def spec(self) -> dict | None:
        return self.manifest.spec

    def close(self) -> None:
        for _, reader in self._readers:
            reader.close()

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, parts={self.parts}, samples={len(self)})"


def dataset_root(path: str | Path) -> Path:
    """The data set folder of ``path`` (a data set folder, or one of its part
    folders); ``path`` itself when it is neither: what a command reads when it
    is given a part, for :func:`pvnet_data.store.outputs.claim_output`."""
    path = Path(path)
    if not (path / MANIFEST).is_file() and (path.parent / MANIFEST).is_file():
        return path.parent
    return path


def open_dataset(path: str | Path, allow_incomplete: bool = False, verify: bool = True) -> Dataset:
    """Open a data set folder (every part) or one part folder of it.

    With ``verify`` (the default) each shard is compared with its checksum in
    the manifest before its first read (:class:`~pvnet_data.store.shards.ShardReader`),
    so a damaged shard raises a :class:`~pvnet_data.errors.DatasetError` naming
    it instead of giving wrong samples; ``verify=False`` skips that (only for
    readers that look at a shard's table alone, such as ``inspect --quick``)."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(path, "no such folder")
    if (path / MANIFEST).is_file():
        manifest = read_manifest(path)
        return Dataset(path, list(manifest.parts), allow_incomplete, verify)
    if (path.parent / MANIFEST).is_file():
        manifest = read_manifest(path.parent)
        if path.name in manifest.parts:
            return Dataset(path.parent, [path.name], allow_incomplete, verify)
    raise DatasetError(path, f"expected a pvnet-data data set folder (with {MANIFEST}) or one of its part "
                             "folders (e.g. out/demo/renders)")
