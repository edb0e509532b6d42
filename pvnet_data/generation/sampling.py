"""Sampling: per-sample seeds, viewpoints and lighting.

**Seeds.** Each sample's random draws come from its own generator, seeded from
the root seed and the sample's index alone (:func:`sample_rng`), so a sample is
the same whatever the shard size, the number of workers or the order of work.

**Viewpoints.** A view direction is the unit vector from the object's centre to
the camera, in the object frame, with elevation measured from the object's x-y
plane (z up) and azimuth from its x axis. Uniform by area on the band between
two elevations means sin(elevation) uniform, azimuth uniform.

**Lighting**, described as plain data for any renderer. Point lights are placed
around the object at ``distance_m`` from its centre, within
``angle_from_camera_deg`` of the direction towards the camera (so that the side
the camera sees is lit), at a random azimuth about that direction.
``intensity`` is the irradiance a light gives at the object centre (the
renderer's intensity is scaled by the squared distance), so the spec's range
means the same whatever the distance.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from pvnet_data.geometry import look_at_R_cam_from_obj, rotation_about_axis, rotation_between

__all__ = ["PART_KEYS", "sample_rng", "scene_rng", "pool_rng", "View", "sample_directions", "pose_from_view", "sample_view",
           "PointLight", "Lighting", "sample_lighting"]

#: Keys of the parts in the per-sample seed; never renumber them.
PART_KEYS = {"renders": 1, "composites": 2, "truncated": 3, "scenes": 5}


def sample_rng(seed: int, part: str, index: int) -> np.random.Generator:
    """The generator of sample ``index`` of ``part``: independent of every other sample."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(PART_KEYS[part], index)))


#: Key of composites' instance pools in the seed, apart from every part's.
POOL_KEY = 4


#: Key of the scenes' set-up (objects, placement, room, lights), apart from every part's views.
SCENE_KEY = 6


def scene_rng(seed: int, scene: int) -> np.random.Generator:
    """The generator of scene ``scene``'s set-up (:mod:`pvnet_data.generation.scenes`):
    the same for every view of it, whichever worker draws them."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(SCENE_KEY, scene)))


def pool_rng(seed: int, block: int, obj_id: int, entry: int) -> np.random.Generator:
    """The generator of entry ``entry`` of object ``obj_id`` in the instance pool
    of composites block ``block`` (:mod:`pvnet_data.generation.instance_pool`)."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=(POOL_KEY, block, obj_id, entry)))


# --- viewpoints -------------------------------------------------------------------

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


# --- lighting ---------------------------------------------------------------------

@dataclass(frozen=True)
class PointLight:
    position_cam: np.ndarray  # (3,) metres, OpenCV camera frame
    color: np.ndarray  # (3,) in [0, 1]
    intensity: float  # renderer units (irradiance at the object times distance^2)


@dataclass(frozen=True)
class Lighting:
    lights: tuple[PointLight, ...]
    ambient: np.ndarray  # (3,) in [0, 1]
    #: The background photo, (H, W, 3) uint8, as the world's environment light
    #: at ``environment_strength`` (``lighting.environment``); None: none.
    environment: Optional[np.ndarray] = None
    environment_strength: float = 0.0

    def params(self) -> dict:
        out = {"ambient": self.ambient.tolist(),
               "lights": [{"position_cam": l.position_cam.tolist(), "color": l.color.tolist(),
                           "intensity": l.intensity} for l in self.lights]}
        if self.environment is not None:
            out["environment_strength"] = self.environment_strength
        return out


def sample_lighting(rng: np.random.Generator, spec, object_center_cam: np.ndarray) -> Lighting:
    """Lights drawn from a :class:`pvnet_data.spec.LightingSpec` for an object whose
    centre is at ``object_center_cam`` (3,) in the camera frame."""
    center = np.asarray(object_center_cam, np.float64)
    to_camera = -center / np.linalg.norm(center)
    R_align = rotation_between([0.0, 0.0, 1.0], to_camera)
    n = int(rng.integers(spec.count[0], spec.count[1] + 1))
    lights = []
    for _ in range(n):
        cos_lo, cos_hi = np.cos(np.radians(spec.angle_from_camera_deg[1])), np.cos(np.radians(spec.angle_from_camera_deg[0]))
        cos_a = rng.uniform(cos_lo, cos_hi)  # uniform by area on the spherical cap
        az = rng.uniform(0.0, 2.0 * np.pi)
        sin_a = np.sqrt(max(0.0, 1.0 - cos_a ** 2))
        direction = R_align @ np.array([sin_a * np.cos(az), sin_a * np.sin(az), cos_a])
        dist = rng.uniform(*spec.distance_m)
        color = np.clip(1.0 - rng.uniform(0.0, spec.color_jitter, size=3), 0.0, 1.0)
        irradiance = rng.uniform(*spec.intensity)
        lights.append(PointLight(center + dist * direction, color, float(irradiance * dist ** 2)))
    ambient = np.full(3, rng.uniform(*spec.ambient))
    return Lighting(tuple(lights), ambient)
