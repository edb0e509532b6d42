"""Randomized lighting, described as plain data for any renderer.

Point lights are placed around the object at ``distance_m`` from its centre,
within ``angle_from_camera_deg`` of the direction towards the camera (so that
the side the camera sees is lit), at a random azimuth about that direction.
``intensity`` is the irradiance a light gives at the object centre (the
renderer's intensity is scaled by the squared distance), so the spec's range
means the same whatever the distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import rotation_between


@dataclass(frozen=True)
class PointLight:
    position_cam: np.ndarray  # (3,) metres, OpenCV camera frame
    color: np.ndarray  # (3,) in [0, 1]
    intensity: float  # renderer units (irradiance at the object times distance^2)


@dataclass(frozen=True)
class Lighting:
    lights: tuple[PointLight, ...]
    ambient: np.ndarray  # (3,) in [0, 1]

    def params(self) -> dict:
        return {"ambient": self.ambient.tolist(),
                "lights": [{"position_cam": l.position_cam.tolist(), "color": l.color.tolist(),
                            "intensity": l.intensity} for l in self.lights]}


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
