"""Symmetric objects: map each pose to its canonical equivalent before keypoint
targets are made, so that the targets of a symmetric object are unambiguous
(PVNet follows BB8 here).

Symmetries come as BOP's ``models_info.json`` gives them: discrete (4x4
object-frame transforms ``S`` with ``model == S model``) and continuous (an axis
and an offset: rotations by any angle about the axis through the offset). The
equivalent poses of ``(R, t)`` are ``(R S_R, R S_t + t)``; the canonical one is
the equivalent pose whose rotation is closest to the identity, i.e. whose
object frame is least rotated from the camera's (continuous symmetries are
searched at ``CONTINUOUS_STEPS`` angles). Pure numpy.
"""

from __future__ import annotations

import numpy as np

from pvnet_data.geometry import rotation_about_axis

__all__ = ["symmetry_transforms", "canonical_pose"]

CONTINUOUS_STEPS = 360


def symmetry_transforms(discrete=(), continuous=()) -> list[np.ndarray]:
    """All (4, 4) symmetry transforms, the identity first. ``discrete``: 4x4
    matrices (or 16 numbers, row-major) in metres; ``continuous``: dicts with
    ``axis`` and ``offset`` (metres), expanded to ``CONTINUOUS_STEPS`` rotations."""
    out = [np.eye(4)]
    for d in discrete:
        out.append(np.asarray(d, np.float64).reshape(4, 4))
    for c in continuous:
        axis = np.asarray(c["axis"], np.float64)
        offset = np.asarray(c.get("offset", [0.0, 0.0, 0.0]), np.float64)
        for k in range(1, CONTINUOUS_STEPS):
            R = rotation_about_axis(axis, 2 * np.pi * k / CONTINUOUS_STEPS)
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = offset - R @ offset  # rotate about the axis through the offset
            out.append(T)
    if discrete and continuous:  # the group they generate: compose each pair
        base = list(out)
        for a in base[1:1 + len(discrete)]:
            for b in base[1 + len(discrete):]:
                out.append(a @ b)
    return out


def canonical_pose(R: np.ndarray, t: np.ndarray, transforms: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The equivalent pose ``(R S_R, R S_t + t)`` whose rotation is nearest the identity.

    Returns:
        ``(R, t)`` of that pose.
    """
    R = np.asarray(R, np.float64)
    best, best_trace = None, -np.inf
    for S in transforms:
        tr = np.trace(R @ S[:3, :3])  # larger trace = smaller rotation angle from the identity
        if tr > best_trace + 1e-12:
            best, best_trace = S, tr
    return R @ best[:3, :3], R @ best[:3, 3] + np.asarray(t, np.float64)
