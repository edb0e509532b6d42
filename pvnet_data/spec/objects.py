"""The ``objects:`` and ``keypoints:`` sections of a spec: the meshes, their
units and symmetries (as BOP's models_info.json), and the keypoints drawn on them."""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

import numpy as np
from pydantic import Field, field_validator

from pvnet_data.spec.types import _Frozen

__all__ = ["ContinuousSymmetry", "SymmetrySpec", "ObjectSpec", "KeypointSpec", "MESH_SUFFIXES"]

#: Mesh files that trimesh reads and the spec accepts (objects, distractors).
MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".stl", ".off")


class ContinuousSymmetry(_Frozen):
    axis: tuple[float, float, float]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @field_validator("axis")
    @classmethod
    def _unit(cls, axis):
        n = sum(a * a for a in axis) ** 0.5
        if n < 1e-9:
            raise ValueError("expected a non-zero axis")
        return tuple(a / n for a in axis)


class SymmetrySpec(_Frozen):
    """As BOP's models_info.json: 4x4 row-major transforms (translation in the
    mesh's units), and axes of continuous symmetry."""

    discrete: tuple[tuple[float, ...], ...] = ()
    continuous: tuple[ContinuousSymmetry, ...] = ()

    @field_validator("discrete")
    @classmethod
    def _rigid(cls, mats):
        for m in mats:
            if len(m) != 16:
                raise ValueError(f"expected 16 numbers (a 4x4 row-major transform), got {len(m)}")
            T = np.asarray(m, float).reshape(4, 4)
            if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4) or not np.allclose(T[3], [0, 0, 0, 1]):
                raise ValueError("expected a rigid transform: an orthonormal rotation and a last row 0 0 0 1")
            if np.linalg.det(T[:3, :3]) < 0:
                raise ValueError("expected a rotation (determinant +1), got a reflection (determinant -1): a "
                                 "symmetry turns the object onto itself, a mirror image is no pose")
        return mats


class ObjectSpec(_Frozen):
    id: int = Field(ge=1, le=65535, description="object id, as BOP's obj_id")
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    mesh: Path
    units: Literal["m", "cm", "mm"]
    symmetric: bool = False
    symmetries: Optional[SymmetrySpec] = None


class KeypointSpec(_Frozen):
    count: int = Field(8, ge=1, le=64)
    surface_samples: int = Field(20000, ge=100, le=2_000_000)
