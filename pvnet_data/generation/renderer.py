"""The interface between the library and an offscreen renderer.

The library never imports OpenGL: generators receive a *factory* (a picklable
callable returning a :class:`Renderer`) from the composition root (``cli.py``)
and call it inside each worker process. The pyrender implementation lives in
``renderers/`` at the top of the repository.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Optional, Protocol

import numpy as np

from pvnet_data.generation.sampling import Lighting

if TYPE_CHECKING:
    from pvnet_data.generation.scene import Scene, SceneMaterial, SceneRender


@dataclass
class RenderResult:
    rgb: Optional[np.ndarray]  #: (H, W, 3) uint8, or None for a depth-only pass
    depth: np.ndarray  #: (H, W) float32, metres along the optical axis, 0 where no surface

    @property
    def mask(self) -> np.ndarray:
        return self.depth > 0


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
               lighting: Optional[Lighting], material: Optional["SceneMaterial"] = None) -> RenderResult:
        """Colour and depth of object ``obj_id`` at pose (R, t) under intrinsics K;
        ``lighting=None`` renders depth only (cheaper); ``material`` scales the
        mesh's base colour and sets its roughness and metallic for this render
        only (None: the mesh's own)."""

    def render_scene(self, scene: "Scene", R_cam_from_world: np.ndarray, t_cam_from_world: np.ndarray,
                     K: np.ndarray, width: int, height: int) -> "SceneRender":
        """A :class:`~pvnet_data.generation.scene.Scene` seen from a camera at
        ``T_cam_from_world``: colour, depth and the exact instance-index image,
        no antialiasing; a backend may keep what it uploaded for ``scene.key``."""

    def close(self) -> None:
        """Free the OpenGL context."""


RendererFactory = Callable[[], Renderer]
