"""The sample: what every part makes, what a shard stores and what its reader
gives back.

A :class:`Sample` is one image with its labels: colour, the instance mask and
depth as :class:`~pvnet_data.placed.Placed` boxes of the image (a pixel of the
mask holds ``i + 1`` where instance ``i`` is visible, 0 elsewhere; depth is in
metres, 0 where no surface is), K, and one :class:`Instance` per annotated
object instance, with BOP's per-instance fields and the keypoint flags. A part
returns it finished, flags included (:func:`pvnet_data.generation.annotations.
add_keypoint_flags`); :func:`pvnet_data.store.shards.write_shard` refuses an
instance without them.

A view of a physically placed scene (and an image imported from a BOP
scene) also has its :class:`SceneCamera`: the camera in the scene's frame.
A shard keeps it in the sample's params, under the keys it always had there
(``cam_R_w2c``, ``cam_t_w2c``, ``view_redraws``); a sample made with one
writes them there, and a sample read back (its params holding them) has it again.

The dict that :func:`pvnet_data.open_dataset` gives users is built from it
(:meth:`Sample.as_dict`); its keys are the field names.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from pvnet_data.placed import Placed

__all__ = ["Instance", "SceneCamera", "Sample"]


@dataclass
class Instance:
    """One annotated object instance of a sample, as BOP's ``scene_gt`` and
    ``scene_gt_info`` define its fields (boxes ``[x, y, w, h]`` with
    w = x_max - x_min, ``[-1, -1, -1, -1]`` when empty), and its keypoints;
    the fields in the order of the shard's instance table."""

    obj_id: int
    R: np.ndarray  #: (3, 3) T_cam_from_obj's rotation
    t: np.ndarray  #: (3,) metres
    K: np.ndarray  #: (3, 3) the intrinsics its pose and keypoints are under
    keypoints_2d: np.ndarray  #: (K+1, 2) projected FPS keypoints, the centre last
    visib_fract: float
    px_count_all: int  #: its whole silhouette, also what is hidden or outside the image
    px_count_visib: int
    bbox_obj: list  #: the whole silhouette's box, not clipped to the image
    bbox_visib: list
    keypoints_in_image: np.ndarray | None = None  #: (K+1,) bool, set by add_keypoint_flags
    keypoints_visible: np.ndarray | None = None  #: (K+1,) bool

    @property
    def flagged(self) -> bool:
        return self.keypoints_in_image is not None and self.keypoints_visible is not None

    def as_dict(self) -> dict:
        """The user's view (the reader's dict): every field by name; flags left
        out when they were not stored (shards of old versions)."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        if not self.flagged:
            out.pop("keypoints_in_image"), out.pop("keypoints_visible")
        return out


@dataclass(frozen=True, eq=False)
class SceneCamera:
    """The camera of a view of a scene, in the scene's (world) frame:
    ``R_cam_from_world`` (3, 3) and ``t_cam_from_world`` (3,) metres, OpenCV
    axes (BOP's ``cam_R_w2c``, ``cam_t_w2c`` in scene_camera.json, there in
    mm); ``view_redraws``: cameras drawn and refused before this one (out of
    the room, too near an object, no target seen), None where it is not known
    (an imported image)."""

    R_cam_from_world: np.ndarray
    t_cam_from_world: np.ndarray
    view_redraws: int | None = None

    def params(self) -> dict:
        """Its entries in a sample's params (JSON), as a shard keeps them."""
        out = {"cam_R_w2c": np.asarray(self.R_cam_from_world).tolist(),
               "cam_t_w2c": np.asarray(self.t_cam_from_world).tolist()}
        if self.view_redraws is not None:
            out["view_redraws"] = int(self.view_redraws)
        return out

    @classmethod
    def from_params(cls, params: dict) -> SceneCamera | None:
        """The scene camera a sample's params hold; None when they hold none."""
        if "cam_R_w2c" not in params or "cam_t_w2c" not in params:
            return None
        redraws = params.get("view_redraws")
        return cls(np.asarray(params["cam_R_w2c"], np.float64).reshape(3, 3),
                   np.asarray(params["cam_t_w2c"], np.float64).reshape(3), None if redraws is None else int(redraws))


@dataclass
class Sample:
    """One image and its labels (module docstring)."""

    index: int  #: its number in its part
    kind: str  #: render, composite, truncated, real
    rgb: np.ndarray  #: (H, W, 3) uint8, RGB order
    K: np.ndarray  #: (3, 3)
    mask: Placed  #: instance ids (uint16 or uint8), placed in the image (H, W)
    depth: Placed | None  #: float32 metres, placed in the image; None when the source has none
    instances: list[Instance] = field(default_factory=list)
    params: dict = field(default_factory=dict)  #: how it was made (JSON)
    rgb_encoded: tuple | None = None  #: (bytes, format) of a file that decodes to ``rgb`` (imports)
    scene_camera: SceneCamera | None = None  #: the camera in its scene's frame (module docstring)

    def __post_init__(self):
        if self.scene_camera is not None:  # kept in the params, as shards always kept it
            self.params = {**self.params, **self.scene_camera.params()}
        else:  # read back, or imported: the params hold it, or nothing does
            self.scene_camera = SceneCamera.from_params(self.params)

    @property
    def shape(self) -> tuple[int, int]:
        return self.rgb.shape[:2]

    def as_dict(self, sample_id: str | None = None) -> dict:
        """The dict view that readers give users: the fields by name (``mask``
        and ``depth`` still placed; :meth:`full_frames` expands them), each
        instance as :meth:`Instance.as_dict`, ``scene_camera`` (a
        :class:`SceneCamera` or None), and ``id`` when given."""
        out = {"id": sample_id} if sample_id is not None else {}
        out.update(index=self.index, kind=self.kind, rgb=self.rgb, depth=self.depth, mask=self.mask,
                   K=self.K, instances=[inst.as_dict() for inst in self.instances], params=self.params,
                   scene_camera=self.scene_camera)
        return out

    @staticmethod
    def full_frames(view: dict) -> dict:
        """``view`` (an :meth:`as_dict`) with ``mask`` and ``depth`` as whole
        frames (uint16, float32) instead of placed boxes."""
        for key, dtype in (("mask", np.uint16), ("depth", np.float32)):
            placed = view[key]
            if placed is not None:
                whole = np.zeros(placed.shape, dtype)
                placed.region(whole)[...] = placed.crop
                view[key] = whole
        return view
