"""Viewpoint sampling: view directions uniform by area, in-plane rotation, distance.

A view direction is the unit vector from the object's centre to the camera,
in the object frame, with elevation measured from the object's x-y plane
(z up) and azimuth from its x axis. Uniform by area on the band between two
elevations means sin(elevation) uniform, azimuth uniform.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import look_at_R_cam_from_obj, rotation_about_axis, rotation_between


@dataclass(frozen=True)
class View:
    """One sampled viewpoint, and the pose it gives."""

    R_cam_from_obj: np.ndarray  # (3, 3)
    t_cam_from_obj: np.ndarray  # (3,) metres
    direction_obj: np.ndarray  # (3,) unit, object centre to camera
    elevation_deg: float
    azimuth_deg: float
    inplane_deg: float
    distance_m: float
    center_px: np.ndarray  # (2,) where the object centre projects

    def params(self) -> dict:
        return {"elevation_deg": self.elevation_deg, "azimuth_deg": self.azimuth_deg,
                "inplane_deg": self.inplane_deg, "distance_m": self.distance_m,
                "center_px": [float(c) for c in self.center_px]}


def sample_directions(rng: np.random.Generator, n: int, elevation_deg=(-90.0, 90.0),
                      azimuth_deg=(0.0, 360.0)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` directions uniform by area on the spherical band; returns
    ``(directions (n, 3), elevation_deg (n,), azimuth_deg (n,))``."""
    s_lo, s_hi = np.sin(np.radians(elevation_deg))
    el = np.arcsin(rng.uniform(s_lo, s_hi, size=n))
    az = np.radians(rng.uniform(azimuth_deg[0], azimuth_deg[1], size=n))
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    return d, np.degrees(el), np.degrees(az)


def pose_from_view(direction_obj: np.ndarray, inplane_deg: float, distance_m: float, center_obj: np.ndarray,
                   K: np.ndarray, center_px: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The object-to-camera pose for a camera at ``distance_m`` from ``center_obj``
    along ``direction_obj``, rolled by ``inplane_deg`` about its optical axis.

    Without ``center_px`` the object centre lies on the optical axis. With it,
    the camera turns about its own centre (the view direction is kept) until
    the object centre projects to ``center_px``.
    """
    R = rotation_about_axis([0.0, 0.0, 1.0], np.radians(inplane_deg)) @ look_at_R_cam_from_obj(direction_obj)
    t = np.array([0.0, 0.0, distance_m]) - R @ np.asarray(center_obj, np.float64)
    if center_px is not None:
        ray = np.linalg.solve(np.asarray(K, np.float64), [center_px[0], center_px[1], 1.0])
        R_turn = rotation_between([0.0, 0.0, 1.0], ray)
        R, t = R_turn @ R, R_turn @ t
    return R, t


def sample_view(rng: np.random.Generator, viewpoints, center_obj: np.ndarray, K: np.ndarray) -> View:
    """One :class:`View` drawn from a :class:`pvnet_data.spec.ViewpointSpec`."""
    d, el, az = sample_directions(rng, 1, viewpoints.elevation_deg, viewpoints.azimuth_deg)
    inplane = float(rng.uniform(*viewpoints.inplane_deg))
    dist = float(rng.uniform(*viewpoints.distance_m))
    jitter = rng.uniform(-1.0, 1.0, size=2) * viewpoints.center_jitter_px
    K = np.asarray(K, np.float64)
    center_px = np.array([K[0, 2], K[1, 2]]) + jitter
    R, t = pose_from_view(d[0], inplane, dist, center_obj, K,
                          center_px if viewpoints.center_jitter_px > 0 else None)
    return View(R, t, d[0], float(el[0]), float(az[0]), inplane, dist, center_px)
