"""The ``camera:``, ``backgrounds:`` and ``renders:`` sections of a spec: the
pinhole camera, the photos behind, and the renders part's viewpoints, lights,
shading, backend and materials."""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

from pydantic import Field, field_validator, model_validator

from pvnet_data.spec.scenes import MaterialSpec
from pvnet_data.spec.types import _Frozen, _range

__all__ = ["CameraSpec", "BackgroundSpec", "ViewpointSpec", "LightingSpec", "SHADINGS", "RENDERERS", "RenderSpec"]


class CameraSpec(_Frozen):
    width: int = Field(ge=8, le=16384)
    height: int = Field(ge=8, le=16384)
    K: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]

    @field_validator("K")
    @classmethod
    def _check_K(cls, K):
        if K[2] != (0.0, 0.0, 1.0) or K[1][0] != 0.0:
            raise ValueError("expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        if K[0][0] <= 0 or K[1][1] <= 0:
            raise ValueError("expected positive focal lengths fx and fy")
        if K[0][1] != 0.0:
            raise ValueError(f"expected no skew (K[0][1] = 0), got {K[0][1]}: the renderer's pinhole camera has "
                             "none; expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        return K


class BackgroundSpec(_Frozen):
    dir: Optional[Path] = None


class ViewpointSpec(_Frozen):
    elevation_deg: _range(-90, 90) = (-90.0, 90.0)
    azimuth_deg: _range(-360, 720) = (0.0, 360.0)
    inplane_deg: _range(-180, 180) = (-180.0, 180.0)
    distance_m: _range(1e-3, 1e4) = (0.5, 1.2)
    center_jitter_px: float = Field(0.0, ge=0.0)

    @model_validator(mode="after")
    def _azimuth_span(self):
        if self.azimuth_deg[1] - self.azimuth_deg[0] > 360:
            raise ValueError("azimuth_deg: expected a span of at most 360 degrees")
        return self


class LightingSpec(_Frozen):
    count: _range(0, 8, integer=True) = (1, 2)
    intensity: _range(0, 1e3) = (2.0, 6.0)
    angle_from_camera_deg: _range(0, 180) = (0.0, 70.0)
    distance_m: _range(1e-3, 1e4) = (1.0, 2.0)
    ambient: _range(0, 1) = (0.15, 0.45)
    color_jitter: float = Field(0.1, ge=0.0, le=1.0)
    #: Strength of the background photo as the world's environment light (the
    #: paper's renders); 0: none. Cycles lights with the photo itself, pyrender
    #: adds its mean colour to the ambient light. Renders only.
    environment: float = Field(0.0, ge=0.0, le=100.0)


#: Colour shading of rendered objects: pyrender's PBR shader (the default) or a
#: lighter Lambert + Blinn-Phong one; silhouettes and depth are the same.
SHADINGS = ("pbr", "phong")


#: The renderer backends a spec may name (``renders.renderer``); each is made by
#: the composition root's registry (``renderers.BACKENDS``), never by the library.
RENDERERS = ("pyrender", "cycles")


class RenderSpec(_Frozen):
    count: int = Field(ge=0, le=10_000_000, description="renders per object")
    viewpoints: ViewpointSpec = ViewpointSpec()
    lighting: LightingSpec = LightingSpec()
    shading: Literal[SHADINGS] = "pbr"
    renderer: Literal[RENDERERS] = "pyrender"
    #: Per-render material ranges; the default changes nothing (the mesh's own).
    materials: MaterialSpec = MaterialSpec()
