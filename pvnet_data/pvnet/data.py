"""Training data: any list of data sets read through ``open_dataset``, turned into
augmented crops with PVNet targets."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pvnet_data.errors import DatasetError
from pvnet_data.geometry import project_points
from pvnet_data.pvnet.augment import augment, augment_stored
from pvnet_data.pvnet.objects import object_mesh
from pvnet_data.pvnet.symmetry import canonical_pose, symmetry_transforms
from pvnet_data.pvnet.targets import class_labels, vector_targets

__all__ = ["ClassTable", "class_table", "PVNetData", "split_items"]


@dataclass(frozen=True)
class ClassTable:
    """The objects a model knows: class index i is ``obj_ids[i]``; ``digests``:
    each object's mesh digest (:func:`pvnet_data.pvnet.objects.mesh_digest`,
    None for an object without a model file), None in a model saved before
    they were recorded."""

    obj_ids: tuple[int, ...]
    keypoints_3d: tuple  # per class, (K+1, 3)
    diameters: tuple
    names: tuple
    digests: tuple | None = None

    @property
    def num_classes(self) -> int:
        return len(self.obj_ids)

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoints_3d[0])

    def index(self, obj_id: int) -> int:
        return self.obj_ids.index(obj_id)

    def to_json(self) -> dict:
        d = {"obj_ids": list(self.obj_ids), "keypoints_3d": [np.asarray(k).tolist() for k in self.keypoints_3d],
             "diameters": list(self.diameters), "names": list(self.names)}
        if self.digests is not None:
            d["mesh_digests"] = list(self.digests)
        return d

    @classmethod
    def from_json(cls, d) -> "ClassTable":
        digests = d.get("mesh_digests")
        if digests is not None and len(digests) != len(d["obj_ids"]):
            raise ValueError(f"{len(digests)} mesh digests for {len(d['obj_ids'])} objects")
        return cls(tuple(d["obj_ids"]), tuple(np.asarray(k) for k in d["keypoints_3d"]), tuple(d["diameters"]),
                   tuple(d["names"]), None if digests is None else tuple(digests))


def class_table(datasets) -> ClassTable:
    """Every object of the data sets, sorted by id, with the digest of its mesh
    (from the first data set that has it); their keypoints must agree."""
    objs: dict[int, dict] = {}
    for ds in datasets:
        for obj_id, info in ds.objects.items():
            if obj_id in objs and not np.allclose(objs[obj_id]["keypoints_3d"], info["keypoints_3d"], atol=1e-7):
                raise DatasetError(ds.root, f"object {obj_id} has other keypoints than in another training data set")
            objs.setdefault(obj_id, info)
    if not objs:
        raise DatasetError(datasets[0].root if datasets else ".", "no objects in the training data")
    counts = {len(o["keypoints_3d"]) for o in objs.values()}
    if len(counts) != 1:
        raise DatasetError(datasets[0].root, f"objects have different keypoint counts {sorted(counts)}")
    ids = tuple(sorted(objs))
    meshes = {i: object_mesh(objs[i]) for i in ids}
    return ClassTable(ids, tuple(objs[i]["keypoints_3d"] for i in ids), tuple(objs[i]["diameter"] for i in ids),
                      tuple(objs[i]["name"] for i in ids),
                      tuple(None if meshes[i] is None else meshes[i].digest for i in ids))


class PVNetData(torch.utils.data.Dataset):
    """Crops of ``input_size`` with their targets. ``items``: (dataset index,
    sample index) pairs; ``augment_spec`` None gives deterministic, unscaled,
    unrotated crops around the first instance (validation).

    Args:
        datasets: the data sets, as ``open_dataset`` gives them.
        items: (dataset index, sample index) pairs.
        classes: the class table.
        input_size: the crops' ``(height, width)``.
        augment_spec: an :class:`~pvnet_data.spec.AugmentSpec`, or None.
        seed: with the epoch and the item, seeds each crop's augmentation.
    """

    def __init__(self, datasets, items, classes: ClassTable, input_size, augment_spec=None, seed: int = 0):
        self.datasets, self.items, self.classes = datasets, list(items), classes
        self.input_size, self.augment_spec, self.seed = tuple(input_size), augment_spec, seed
        self.epoch = 0
        self._symmetries = {}
        for ds in datasets:
            for obj_id, info in ds.objects.items():
                disc = info.get("symmetries_discrete") or []
                cont = info.get("symmetries_continuous") or []
                if disc or cont:
                    self._symmetries[obj_id] = symmetry_transforms(disc, cont)
        self._max_instances = None

    @property
    def max_instances(self) -> int:
        """The most instances a sample of ``items`` holds (the batch's
        ``instance_keypoints`` rows), read from the annotation tables."""
        if self._max_instances is None:
            counts = {d: np.bincount(self.datasets[d].instance_table()["sample"], minlength=len(self.datasets[d]))
                      for d in {d for d, _ in self.items}}
            self._max_instances = max([int(counts[d][j]) for d, j in self.items] + [1])
        return self._max_instances

    def __len__(self) -> int:
        return len(self.items)

    def keypoints(self, inst) -> np.ndarray:
        """The instance's 2D keypoints, from its canonical pose when the object is symmetric."""
        transforms = self._symmetries.get(inst["obj_id"])
        if transforms is None:
            return np.asarray(inst["keypoints_2d"], np.float64)
        R, t = canonical_pose(inst["R"], inst["t"], transforms)
        kp3 = self.classes.keypoints_3d[self.classes.index(inst["obj_id"])]
        return project_points(kp3, inst["K"], R, t)

    def _epoch_item(self, i):
        """``i`` or an ``(epoch, i)`` pair (what the trainer's sampler yields, so
        that persistent workers need not be told the epoch)."""
        if isinstance(i, (tuple, list)):
            return int(i[0]), int(i[1])
        return self.epoch, int(i)

    def __getitem__(self, i):
        """One crop and its targets, made the straightforward way (the
        reference the batched path of :meth:`fill` is tested against)."""
        epoch, i = self._epoch_item(i)
        d, j = self.items[i]
        sample = self.datasets[d][j]
        rng = np.random.default_rng([self.seed, epoch, i])
        kps = [self.keypoints(x) for x in sample["instances"]]
        focus = None if self.augment_spec is not None else 0
        img, mask, kps, M = augment(rng, sample, kps, self.input_size, self.augment_spec, focus=focus)
        mask, kps, classes = self._known(sample["instances"], mask, kps)
        return {
            "image": torch.from_numpy(np.ascontiguousarray(img)),
            "label": torch.from_numpy(class_labels(mask, classes)),
            "vertex": torch.from_numpy(vector_targets(mask, kps) if kps else
                                       np.zeros((self.classes.num_keypoints, 2) + self.input_size, np.float32)),
            "mask": torch.from_numpy(mask.astype(np.int64)),
            "keypoints": torch.from_numpy(np.asarray(kps[0] if kps else np.full((self.classes.num_keypoints, 2), np.nan),
                                                     np.float32)),
            "class": torch.tensor(classes[0] if classes else -1),
        }

    def _known(self, instances, mask, kps):
        """Instances of objects the model does not know become background."""
        keep = [k for k, x in enumerate(instances) if x["obj_id"] in self.classes.obj_ids]
        if len(keep) == len(instances):
            return mask, kps, [self.classes.index(x["obj_id"]) for x in instances]
        remap = np.zeros(len(instances) + 1, np.uint16)
        for new, old in enumerate(keep):
            remap[old + 1] = new + 1
        return remap[mask], [kps[k] for k in keep], [self.classes.index(instances[k]["obj_id"]) for k in keep]

    def fill(self, i, out: dict, b: int) -> None:
        """Crop ``i`` (an index or ``(epoch, i)``) into row ``b`` of the batch
        tensors ``out`` (:func:`pvnet_data.pvnet.loader.empty_batch`): the crop,
        its instance mask and class labels as uint8, and each instance's
        keypoints; the vector targets are made from these where the batch goes
        (:func:`pvnet_data.pvnet.targets.batch_targets`, on the GPU when training
        on one). Equal to ``self[i]`` (the vectors within float32 rounding),
        without whole-image colour swaps and masks or per-sample copies."""
        epoch, i = self._epoch_item(i)
        d, j = self.items[i]
        rng = np.random.default_rng([self.seed, epoch, i])
        focus = None if self.augment_spec is not None else 0
        bgr, crop, origin, instances = self.datasets[d].read_boxed(j, bgr=True)  # as stored: no whole-image work
        kps = [self.keypoints(x) for x in instances]
        img, mask, kps, _ = augment_stored(rng, bgr, crop, origin, instances, kps, self.input_size,
                                           self.augment_spec, focus=focus)
        mask, kps, classes = self._known(instances, mask, kps)
        if len(kps) > out["instance_keypoints"].shape[1]:
            raise DatasetError(self.datasets[d].root, f"sample {j}: {len(kps)} instances, more than the "
                                                      f"{out['instance_keypoints'].shape[1]} counted")
        out["image"][b].numpy()[...] = img
        out["mask"][b].numpy()[...] = mask
        lut = np.zeros(len(classes) + 1, np.uint8)
        lut[1:] = np.asarray(classes, np.int64) + 1
        np.take(lut, mask, out=out["label"][b].numpy())
        rows = out["instance_keypoints"][b].numpy()
        rows[...] = np.nan
        for k, kp in enumerate(kps):
            rows[k] = kp
        out["keypoints"][b] = torch.from_numpy(np.asarray(kps[0], np.float32)) if kps else float("nan")
        out["class"][b] = classes[0] if classes else -1


def split_items(datasets, val_fraction: float, seed: int):
    """All (dataset, sample) pairs, and a held-out share of them drawn with ``seed``.

    Returns:
        ``(train_items, held_items)``: lists of (dataset index, sample index).
    """
    items = [(d, j) for d, ds in enumerate(datasets) for j in range(len(ds))]
    if val_fraction <= 0:
        return items, []
    rng = np.random.default_rng(seed)
    held = set(rng.choice(len(items), size=max(1, int(round(val_fraction * len(items)))), replace=False).tolist())
    return [x for k, x in enumerate(items) if k not in held], [x for k, x in enumerate(items) if k in held]
