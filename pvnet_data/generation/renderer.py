"""The interface between the library and an offscreen renderer, and the values
that cross it.

The library never imports OpenGL: generators receive a *factory* (a picklable
callable returning a :class:`Renderer`) from the composition root (``cli.py``)
and call it inside each worker process. The backends live in ``renderers/``
at the top of the repository.

What a backend draws is data, made here and beside here, with what every
backend derives from it computed once: :class:`RenderResult`; the lighting of
one object (:class:`~pvnet_data.generation.sampling.Lighting`, its lamps in the
object's frame with their power in watts: :func:`object_lamps`); the camera
from K with its depth range (:class:`Camera`, :meth:`ObjectExtent.clip_range`);
the materials (:mod:`pvnet_data.generation.materials`: the one rule of base
colour, roughness and metallic); the placed scene, its surfaces and lights
(:mod:`pvnet_data.generation.scene`). A backend translates these into its own
terms, and computes none of them again.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Optional, Protocol

import numpy as np

from pvnet_data.generation.sampling import Lighting, PointLight
from pvnet_data.generation.scene import Scene, SceneRender, lamp_power_w

if TYPE_CHECKING:
    from pvnet_data.generation.materials import Material

__all__ = ["Camera", "Lighting", "ObjectExtent", "ObjectLamp", "PointLight", "RenderResult", "Renderer",
           "RendererFactory", "object_lamps"]


@dataclass
class RenderResult:
    rgb: Optional[np.ndarray]  #: (H, W, 3) uint8, or None for a depth-only pass
    depth: np.ndarray  #: (H, W) float32, metres along the optical axis, 0 where no surface

    @property
    def mask(self) -> np.ndarray:
        return self.depth > 0


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera, OpenCV's convention: intrinsics ``K`` (3, 3) float64
    without skew, a ``width`` x ``height`` image whose pixel (u, v) is sampled
    at its centre, where ``K @ (R x + t)`` puts it; the pose ``R``, ``t`` of
    the frame it sees (an object's or the world's) in its own; depths drawn
    between ``near`` and ``far`` metres. Make it with :meth:`of`."""

    K: np.ndarray
    width: int
    height: int
    R: np.ndarray
    t: np.ndarray
    near: float
    far: float

    @classmethod
    def of(cls, K, width: int, height: int, R, t, clip: tuple[float, float]) -> "Camera":
        """The camera of ``K`` (refused with skew: no backend's pinhole camera has one)."""
        K = np.asarray(K, np.float64)
        if abs(K[0, 1]) > 1e-9:
            raise ValueError("a renderer's pinhole camera has no skew; K[0, 1] must be 0")
        return cls(K, int(width), int(height), np.asarray(R, np.float64), np.asarray(t, np.float64).reshape(3),
                   float(clip[0]), float(clip[1]))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])


@dataclass(frozen=True)
class ObjectExtent:
    """Where a mesh is: the centre of its bounding box and the radius of the
    sphere about that centre that holds every vertex (metres, its own frame)."""

    center: np.ndarray
    radius: float

    @classmethod
    def of(cls, mesh) -> "ObjectExtent":
        center = np.asarray(mesh.bounds).mean(axis=0)
        return cls(center, float(np.linalg.norm(np.asarray(mesh.vertices) - center, axis=1).max()))

    def clip_range(self, R: np.ndarray, t: np.ndarray) -> tuple[float, float]:
        """The depth range ``(near, far)`` of a camera that sees the object at
        pose (R, t): its sphere, with a margin, and never nearer than 1 mm."""
        z = float((R @ self.center + t)[2])
        return max(1e-3, z - 1.5 * self.radius), z + 1.5 * self.radius + 1e-3


@dataclass(frozen=True, eq=False)
class ObjectLamp:
    """A point lamp of an object render, in the object's frame: ``position``
    (3,) metres, ``color`` (3,) in [0, 1], ``intensity`` candela."""

    position: np.ndarray
    color: np.ndarray
    intensity: float

    @property
    def power_w(self) -> float:
        return lamp_power_w(self.intensity)


def object_lamps(lighting: Lighting, R: np.ndarray, t: np.ndarray) -> list[ObjectLamp]:
    """``lighting``'s point lights (in the camera's frame) in the frame of an
    object at pose (R, t) in the camera's."""
    return [ObjectLamp(R.T @ (np.asarray(light.position_cam, np.float64) - t), np.asarray(light.color, np.float64),
                       float(light.intensity)) for light in lighting.lights]


class Renderer(Protocol):
    """Renders one object at a time, or a whole scene; each pixel (u, v) is
    sampled at its centre, exactly where ``K @ (R x + t)`` puts it (OpenCV convention).

    These are all the methods the library calls on a renderer, and only those:
    a backend needs nothing else, and a part that wants more adds it here first
    (tests/renderers/test_renderer_registry.py scans the library's calls). Settings such
    as the shading are fixed when the factory makes the renderer."""

    def add_object(self, obj_id: int, mesh) -> None:
        """Upload a mesh (a ``trimesh.Trimesh`` in metres) once, for all later renders."""

    def render(self, obj_id: int, R: np.ndarray, t: np.ndarray, K: np.ndarray, width: int, height: int,
               lighting: Optional[Lighting], material: Optional["Material"] = None) -> RenderResult:
        """Colour and depth of object ``obj_id`` at pose (R, t) under intrinsics K;
        ``lighting=None`` renders depth only (cheaper); ``material`` (a
        :class:`~pvnet_data.generation.materials.Material`) applies to the
        mesh's own for this render only (None: the mesh's own)."""

    def render_scene(self, scene: Scene, R_cam_from_world: np.ndarray, t_cam_from_world: np.ndarray,
                     K: np.ndarray, width: int, height: int) -> SceneRender:
        """A :class:`~pvnet_data.generation.scene.Scene` seen from a camera at
        ``T_cam_from_world``: colour, depth and the exact instance-index image,
        no antialiasing; a backend may keep what it uploaded for ``scene.key``."""

    def render_scene_silhouette(self, scene: Scene, j: int, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                                width: int, height: int) -> Optional[RenderResult]:
        """The depth-only render of ``scene.objects[j]`` alone at (R, t) (camera
        from object) under K, whose silhouette is ``render(obj_id, R, t, K, width,
        height, None)``'s pixel for pixel, drawn with what the backend holds for
        the scene it last drew (no context or upload of its own); None where it
        cannot (the caller then calls ``render``): whole silhouettes of a
        scene's targets (:func:`pvnet_data.generation.tiles.whole_silhouettes`)."""

    def close(self) -> None:
        """Free the OpenGL context."""


RendererFactory = Callable[[], Renderer]
