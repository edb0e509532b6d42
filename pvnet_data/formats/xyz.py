"""Object-coordinate maps of a data set's instances, in Python, without OpenGL:
each pixel's point of the object (its own frame, metres) that the instance
shows there, whole (as if alone: also where other objects hide it).

:func:`object_coordinates` ray casts the instance's stored model
(:func:`pvnet_data.geometry.raycast_object_coordinates`: exact, numpy only)
through every pixel centre. The exports' maps (``export --format bop --xyz``,
GDRNPP's ``xyz_crop``) are back-projected from the renderer's depth of the
instance alone instead (:func:`pvnet_data.formats.bop_export.xyz_crop`): the
same points, and the same pixels but for the silhouette's edge, where the
rasterizer and a ray may decide a pixel centre on a triangle's edge
differently.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pvnet_data.assets.models import load_mesh
from pvnet_data.errors import DatasetError
from pvnet_data.geometry import raycast_object_coordinates

__all__ = ["object_coordinates"]

_MESHES: dict = {}


def _mesh(path: str):
    key = (path, Path(path).stat().st_mtime_ns)
    if key not in _MESHES:
        mesh = load_mesh(path, "m")
        _MESHES[key] = (np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64))
    return _MESHES[key]


def object_coordinates(dataset, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
    """Instance ``j`` of sample ``i`` of ``dataset`` (an
    :func:`~pvnet_data.open_dataset` data set): ``(hit, xyz)``, its whole
    silhouette (H, W) bool and its object coordinates (H, W, 3) float64 in
    metres (zeros off it), by ray casting its stored model at its pose (R, t)
    under its K through each pixel centre (integers, OpenCV's convention)."""
    sample = dataset[i]
    if not 0 <= j < len(sample["instances"]):
        raise IndexError(f"sample {i} has {len(sample['instances'])} instances, not an instance {j}")
    inst = sample["instances"][j]
    info = dataset.objects.get(int(inst["obj_id"]))
    path = info.get("model_path") if info else None
    if not path or not Path(path).is_file():
        raise DatasetError(dataset.root, f"object {inst['obj_id']} has no stored model to ray cast "
                                         f"({path or 'no model_file in the manifest'})")
    vertices, faces = _mesh(path)
    H, W = sample["rgb"].shape[:2]
    return raycast_object_coordinates(vertices, faces, inst["K"], inst["R"], inst["t"], W, H)
