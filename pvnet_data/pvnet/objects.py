"""Which object an id names: a trained model's objects against a data set's.

A model knows each of its objects by id, name, diameter and 3D keypoints (its
class table) and, for runs trained since this module exists, by the digest of
the mesh it was trained on (:func:`mesh_digest` of the training data set's
model file). ``evaluate`` puts a data set's objects beside the model's
(:func:`other_objects`): an id is the same object when

1. the mesh digests are equal (the same mesh), or else
2. the diameters agree within :data:`DIAMETER_TOLERANCE` and the model's
   keypoints are the data set's, or lie on the data set's mesh, within
   :data:`KEYPOINT_TOLERANCE` of the diameter (the same mesh exported again,
   in another vertex order or another file format; a run saved before the
   digests, which has none).

Anything else is another object: its poses would be measured against a mesh
the model never learnt, and its figures (an ADD of 1e30 m) say nothing.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["DIAMETER_TOLERANCE", "KEYPOINT_TOLERANCE", "ObjectMesh", "object_mesh", "mesh_digest", "same_object",
           "other_objects", "training_boxes"]

#: Diameters within this share of each other may be the same object.
DIAMETER_TOLERANCE = 0.01
#: Keypoints within this share of the diameter of each other (or of a surface) are the same.
KEYPOINT_TOLERANCE = 0.01


@dataclass(frozen=True)
class ObjectMesh:
    """A data set's model of an object, in metres."""

    vertices: np.ndarray  #: (N, 3) float64
    faces: np.ndarray  #: (F, 3) int64

    @property
    def digest(self) -> str:
        return mesh_digest(self.vertices, self.faces)


def mesh_digest(vertices, faces) -> str:
    """The SHA-256 of a mesh's geometry: its vertices (float64, metres) and faces."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, np.int64).tobytes())
    return h.hexdigest()


def object_mesh(info: dict) -> ObjectMesh | None:
    """The model of a data set's object entry (its ``model_path``), or None when
    the entry has no model file."""
    path = info.get("model_path")
    if not path or not Path(path).is_file():
        return None
    from pvnet_data.assets.models import load_mesh

    mesh = load_mesh(path, "m")
    return ObjectMesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64))


def _surface_distance(points: np.ndarray, mesh: ObjectMesh, chunk: int = 200_000) -> np.ndarray:
    """Each point's distance to the nearest triangle of ``mesh``."""
    out = np.full(len(points), np.inf)
    for a in range(0, len(mesh.faces), chunk):
        tri = mesh.vertices[mesh.faces[a:a + chunk]]
        for k, p in enumerate(np.asarray(points, np.float64)):
            d = np.linalg.norm(_closest_on_triangles(p, tri) - p, axis=1)
            out[k] = min(out[k], float(np.nan_to_num(d, nan=np.inf).min()))
    return out


def _closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """The point of each triangle (F, 3, 3) nearest ``p`` (3,): Ericson's
    ClosestPtPointTriangle ("Real-Time Collision Detection", 5.1.5), its seven
    regions tested in its order for all triangles at once."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac = b - a, c - a
    dot = lambda u, v: np.einsum("ij,ij->i", u, v)  # noqa: E731
    d1, d2 = dot(ab, p - a), dot(ac, p - a)
    d3, d4 = dot(ab, p - b), dot(ac, p - b)
    d5, d6 = dot(ab, p - c), dot(ac, p - c)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        on_ab = a + (d1 / (d1 - d3))[:, None] * ab
        on_ac = a + (d2 / (d2 - d6))[:, None] * ac
        on_bc = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[:, None] * (c - b)
        total = va + vb + vc
        inside = a + (vb / total)[:, None] * ab + (vc / total)[:, None] * ac
    regions = [(d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (vc <= 0) & (d1 >= 0) & (d3 <= 0),
               (d6 >= 0) & (d5 <= d6), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
               (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)]
    return np.select([r[:, None] for r in regions], [a, b, on_ab, c, on_ac, on_bc], default=inside)


def same_object(diameter: float, keypoints, digest: str | None, info: dict, mesh: ObjectMesh | None) -> str | None:
    """None when the model's object (its ``diameter``, ``keypoints`` (K+1, 3)
    with the centre last, mesh ``digest`` or None) is the data set's (its
    object entry ``info`` and its ``mesh``, or None); else why not, in a few
    words."""
    if digest is not None and mesh is not None and digest == mesh.digest:
        return None
    theirs = float(info["diameter"])
    if abs(theirs - diameter) > DIAMETER_TOLERANCE * diameter:
        return f"the diameters differ by {100 * abs(theirs - diameter) / diameter:.1f} %"
    kp = np.asarray(keypoints, np.float64)
    tol = KEYPOINT_TOLERANCE * diameter
    ds_kp = np.asarray(info.get("keypoints_3d", np.zeros((0, 3))), np.float64)
    if ds_kp.shape == kp.shape and np.abs(ds_kp - kp).max() <= tol:
        return None
    if mesh is None or len(mesh.faces) == 0:
        return "other keypoints, and no model file to compare the surface with"
    off = _surface_distance(kp[:-1], mesh)  # the last keypoint is the centre, inside the object
    centre = np.asarray(info.get("center_3d", kp[-1]), np.float64)
    centre_off = float(np.linalg.norm(centre - kp[-1]))
    if off.max() <= tol and centre_off <= tol:
        return None
    return (f"another surface: the model's keypoints lie up to {1000 * off.max():.1f} mm off it (tolerance "
            f"{1000 * tol:.2f} mm)" if off.max() > tol else
            f"another centre, {1000 * centre_off:.1f} mm from the model's")


def other_objects(classes, objects: dict, meshes: dict) -> list[tuple[int, str]]:
    """``(obj_id, why)`` for each object of a data set (``objects``: obj_id ->
    its entry; ``meshes``: obj_id -> :func:`object_mesh`) whose id the model
    (its :class:`~pvnet_data.pvnet.data.ClassTable` ``classes``) knows as
    another object."""
    out = []
    for c, oid in enumerate(classes.obj_ids):
        if oid not in objects:
            continue
        digest = classes.digests[c] if classes.digests else None
        why = same_object(float(classes.diameters[c]), classes.keypoints_3d[c], digest, objects[oid],
                          meshes.get(oid))
        if why is not None:
            out.append((oid, why))
    return out


def training_boxes(classes, data_paths) -> tuple[dict, list[str]]:
    """The 3D boxes of the model's objects (obj_id -> (8, 3) corners) from the
    data sets it was trained on (``data_paths``, a run's settings.json), for
    ``predict``'s pictures; the poses need no data set. An object that one of
    them now holds as another object (the data set was made again since) gives
    no box, and a note saying so.

    Returns:
        ``(corners, notes)``.
    """
    from pvnet_data.store.dataset import open_dataset

    corners, notes = {}, []
    for path in data_paths:
        ds = open_dataset(path)
        wanted = {oid: info for oid, info in ds.objects.items() if oid in classes.obj_ids and oid not in corners}
        changed = dict(other_objects(classes, wanted, {oid: object_mesh(info) for oid, info in wanted.items()}))
        for oid, info in wanted.items():
            if oid in changed:
                notes.append(f"{path}: obj {oid} is another object there now than the model's ({changed[oid]}): "
                             "no 3D box drawn for it")
            else:
                corners[oid] = info["corners_3d"]
    return corners, notes
