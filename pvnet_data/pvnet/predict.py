"""From PVNet's outputs to poses, and the pose errors of one image's instances
against its ground truth (shared by ``pvnet-data evaluate`` and the pose
validation during training)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pvnet_data import metrics
from pvnet_data.assets.models import load_mesh
from pvnet_data.pvnet.model import normalize
from pvnet_data.pvnet.pnp import epnp, uncertainty_pnp
from pvnet_data.pvnet.voting import instance_masks, ransac_vote

__all__ = ["predict_poses", "predict_poses_batch", "predict_in_batches", "poses_from_outputs", "match_instances", "InstanceError", "instance_errors", "model_points"]


@torch.no_grad()
def predict_poses(model, classes, rgb: np.ndarray, K: np.ndarray, device="cpu", pnp: str = "uncertainty",
                  seed: int = 0, min_pixels: int = 50) -> list[dict]:
    """Poses of every instance PVNet finds in an image: per class, the predicted
    pixels split into instances by centre voting, then keypoint voting per
    instance and PnP.

    Args:
        model: a PVNet (or anything returning its ``(seg, vertex)`` outputs).
        classes: the model's :class:`~pvnet_data.pvnet.data.ClassTable`.
        rgb: the image, (H, W, 3) uint8.
        K: the (3, 3) intrinsics.
        device: where to run the model.
        pnp: ``"uncertainty"`` (PVNet's uncertainty-driven PnP) or ``"epnp"``.
        seed: seed of the RANSAC voting.
        min_pixels: the fewest pixels of a class or an instance to consider.

    Returns:
        One dict per instance found: ``obj_id``, ``name``, ``R``, ``t``,
        ``keypoints_2d``, ``cov``, ``pixels`` and ``center_2d``.
    """
    return predict_poses_batch(model, classes, [rgb], [K], device, pnp, [seed], min_pixels)[0]


@torch.no_grad()
def predict_poses_batch(model, classes, images: list[np.ndarray], Ks: list[np.ndarray], device="cpu",
                        pnp: str = "uncertainty", seeds: list[int] | None = None,
                        min_pixels: int = 50) -> list[list[dict]]:
    """:func:`predict_poses` for several images of one size: one forward pass
    for all of them, then voting per image on the device. Returns one list of
    instances per image."""
    seeds = list(range(len(images))) if seeds is None else seeds
    seg, vertex = _forward(model, images, device)
    return [poses_from_outputs(seg[b], vertex[b], classes, K, pnp, seed, min_pixels)
            for b, (K, seed) in enumerate(zip(Ks, seeds))]


@torch.no_grad()
def _forward(model, images: list[np.ndarray], device):
    """The network's ``(seg, vertex)`` for images of one size, in one pass."""
    return model(normalize(torch.from_numpy(np.stack(images)).to(device)))


def predict_in_batches(model, classes, samples, device="cpu", pnp: str = "uncertainty", batch_size: int = 8):
    """Predictions for a stream of ``(seed, sample)`` pairs (samples with ``rgb``
    and ``K``), ``batch_size`` consecutive images of one size to a forward pass,
    then voting and PnP per image as :func:`predict_poses_batch` does; yields
    ``(seed, sample, instances found)`` in order, each image as soon as its
    poses are found (so that a progress bar over the results counts finished
    images, not images read)."""
    pending: list = []

    def flush():
        batch = list(pending)
        pending.clear()
        seg, vertex = _forward(model, [s["rgb"] for _, s in batch], device)  # outputs without gradients
        for b, (seed, s) in enumerate(batch):
            yield seed, s, poses_from_outputs(seg[b], vertex[b], classes, s["K"], pnp, seed)

    for seed, sample in samples:
        if pending and (len(pending) == batch_size or pending[0][1]["rgb"].shape != sample["rgb"].shape):
            yield from flush()
        pending.append((seed, sample))
    if pending:
        yield from flush()


def poses_from_outputs(seg, vertex, classes, K: np.ndarray, pnp: str = "uncertainty", seed: int = 0,
                       min_pixels: int = 50) -> list[dict]:
    """One image's instances and poses from its PVNet outputs, ``seg`` (C+1, H, W)
    and ``vertex`` (C, K+1, 2, H, W), on their device (see :func:`predict_poses`)."""
    labels = seg.argmax(0)
    found = []
    for c, obj_id in enumerate(classes.obj_ids):
        mask = labels == c + 1
        if int(mask.sum()) < min_pixels:
            continue
        field = vertex[c].float()
        field = field / field.norm(dim=1, keepdim=True).clamp_min(1e-9)
        for k, inst in enumerate(instance_masks(mask, field[-1], min_pixels=min_pixels, seed=seed)):
            r = ransac_vote(inst, field, seed=seed + 7919 * k)
            mean, cov = r.mean.cpu().numpy().astype(np.float64), r.cov.cpu().numpy().astype(np.float64)
            kp3 = np.asarray(classes.keypoints_3d[c])
            try:
                R, t = uncertainty_pnp(kp3, mean, cov, K) if pnp == "uncertainty" else epnp(kp3, mean, K)
            except ValueError:
                continue
            found.append({"obj_id": obj_id, "name": classes.names[c], "R": R, "t": t, "keypoints_2d": mean,
                          "cov": cov, "pixels": int(inst.sum()), "center_2d": mean[-1]})
    return found


def match_instances(gt_instances, predictions) -> list[tuple[int, dict | None]]:
    """Pairs ``(gt index, prediction or None)``, one per ground-truth instance:
    each prediction of the same object used once, nearest projected centre first."""
    used, pairs = set(), []
    for g, inst in enumerate(gt_instances):
        cands = [(np.linalg.norm(p["center_2d"] - inst["keypoints_2d"][-1]), i) for i, p in enumerate(predictions)
                 if p["obj_id"] == inst["obj_id"] and i not in used]
        if cands:
            _, i = min(cands)
            used.add(i)
            pairs.append((g, predictions[i]))
        else:
            pairs.append((g, None))
    return pairs


def model_points(info: dict) -> np.ndarray:
    """The vertices (metres) of an object's model, from its data set entry."""
    return np.asarray(load_mesh(info["model_path"], "m").vertices)


@dataclass
class InstanceError:
    """The pose errors of one ground-truth instance; NaN errors when no
    prediction matched it (``prediction`` is None)."""

    obj_id: int
    instance: dict
    prediction: dict | None
    add: float  #: ADD, or ADD-S for a symmetric object (metres)
    proj: float  #: 2D projection error (pixels)
    te: float  #: translation error (metres)
    re: float  #: rotation error (degrees)

    @property
    def found(self) -> bool:
        return self.prediction is not None


def instance_errors(instances, predictions, objects: dict, points: dict) -> list[InstanceError]:
    """Match an image's ground-truth ``instances`` to ``predictions`` and compute
    each one's ADD(-S), 2D projection, translation and rotation errors.

    ``objects`` maps obj_id to the data set's object entries (``model_path``,
    ``symmetric``); ``points`` is a cache obj_id -> model points, filled here
    the first time an object is needed."""
    out = []
    for g, p in match_instances(instances, predictions):
        inst = instances[g]
        oid = inst["obj_id"]
        info = objects[oid]
        if oid not in points:
            points[oid] = model_points(info)
        if p is None:
            out.append(InstanceError(oid, inst, None, np.nan, np.nan, np.nan, np.nan))
            continue
        pts = points[oid]
        out.append(InstanceError(
            oid, inst, p,
            add=metrics.add_or_adds(p["R"], p["t"], inst["R"], inst["t"], pts, bool(info.get("symmetric"))),
            proj=metrics.proj2d(p["R"], p["t"], inst["R"], inst["t"], inst["K"], pts),
            te=metrics.translation_error(p["t"], inst["t"]),
            re=metrics.rotation_error_deg(p["R"], inst["R"])))
    return out
