"""The ``composites:`` section of a spec: Cut-and-Paste composites (instances
and distractors pasted onto photos, with occlusion and blending)."""

from __future__ import annotations

from typing import Literal, Optional

from pydantic import Field, field_validator, model_validator

from pvnet_data.spec.bop import DistractorSource
from pvnet_data.spec.renders import LightingSpec, ViewpointSpec
from pvnet_data.spec.scenes import MaterialSpec
from pvnet_data.spec.types import _Frozen, _range

__all__ = ["BLEND_MODES", "DistractorSpec", "PoolSpec", "CompositeSpec"]

BLEND_MODES = ("none", "gaussian", "box", "motion", "poisson")


class DistractorSpec(DistractorSource):
    """``composites.distractors``: meshes pasted unannotated, from a folder
    (``dir``, ``units``) or a BOP models folder (``bop_models``, ``ids``)."""

    count: _range(0, 16, integer=True) = (0, 2)  #: per composite


class PoolSpec(_Frozen):
    """``composites.pool``: see :mod:`pvnet_data.generation.instance_pool`."""

    uses: int = Field(8, ge=1, le=1000, description="composites a rendered instance appears in, on average")
    block: int = Field(64, ge=1, le=1024, description="composites sharing a pool (two blocks kept in memory)")


class CompositeSpec(_Frozen):
    count: int = Field(ge=0, le=10_000_000, description="composites per object")
    instances: _range(1, 32, integer=True) = (1, 4)
    distractors: DistractorSpec = DistractorSpec()
    source: str = "render"
    source_min_visib_fract: float = Field(0.9, ge=0.0, le=1.0)
    scale: _range(0.05, 20) = (0.8, 1.2)
    inplane_deg: _range(-180, 180) = (-30.0, 30.0)
    blending: tuple[Literal[BLEND_MODES], ...] = BLEND_MODES
    min_visib_fract: float = Field(0.1, ge=0.0, le=1.0)
    below_min: Literal["redraw", "drop"] = "redraw"
    max_redraws: int = Field(20, ge=0, le=1000)
    viewpoints: Optional[ViewpointSpec] = None
    lighting: Optional[LightingSpec] = None
    materials: Optional[MaterialSpec] = None  #: rendered instances' material ranges; None: the renders'
    #: How instances hide each other: ``depth`` (per pixel, the nearest surface
    #: shows, as a camera sees it) or ``random`` (the paper's random 2D order:
    #: later layers in front whatever their depth). None: ``depth`` for
    #: rendered instances, ``random`` for cut ones, which have no common depth.
    occlusion: Optional[Literal["depth", "random"]] = None
    #: None: every instance a fresh render. A pool: each rendered instance pasted
    #: into ``uses`` composites on average, turned to a new place and roll each
    #: time (exact poses, resampled pixels); needs ``source: render``.
    pool: Optional[PoolSpec] = None

    @property
    def occlusion_mode(self) -> str:
        return self.occlusion or ("depth" if self.source == "render" else "random")

    @model_validator(mode="after")
    def _occlusion_needs_renders(self):
        if self.occlusion == "depth" and self.source != "render":
            raise ValueError("occlusion: depth needs rendered instances (source: render); cut instances each keep "
                             "their own K, so no common depth order exists: use random")
        if self.pool is not None and self.source != "render":
            raise ValueError("pool: needs rendered instances (source: render); cut instances are already "
                             "used again from their data set")
        return self

    @field_validator("blending")
    @classmethod
    def _some_blending(cls, modes):
        if not modes:
            raise ValueError(f"expected at least one of {', '.join(BLEND_MODES)}")
        return modes
