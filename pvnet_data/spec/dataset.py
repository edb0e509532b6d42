"""The whole spec, :class:`DatasetSpec`: every section, the output folder and
the schema version."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, Optional

from pydantic import ConfigDict, Field, field_validator

from pvnet_data.spec.composites import CompositeSpec
from pvnet_data.spec.cycles import CyclesSpec
from pvnet_data.spec.objects import KeypointSpec, ObjectSpec
from pvnet_data.spec.renders import BackgroundSpec, CameraSpec, LightingSpec, RenderSpec, ViewpointSpec
from pvnet_data.spec.scenes import MaterialSpec, ScenesSpec
from pvnet_data.spec.train import TrainSpec
from pvnet_data.spec.types import _Frozen

__all__ = ["SCHEMA_VERSION", "OutputSpec", "DatasetSpec"]

SCHEMA_VERSION = 1


class OutputSpec(_Frozen):
    dir: Path
    shard_size: int = Field(256, ge=1, le=100_000)
    image_format: Literal["jpg", "png"] = "jpg"
    jpeg_quality: int = Field(95, ge=1, le=100)


class DatasetSpec(_Frozen):
    schema_version: Literal[1] = Field(alias="schema")
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    seed: int = Field(0, ge=0, lt=2**63)
    objects: tuple[ObjectSpec, ...] = Field(min_length=1)
    keypoints: KeypointSpec = KeypointSpec()
    camera: CameraSpec
    backgrounds: BackgroundSpec = BackgroundSpec()
    renders: RenderSpec
    composites: Optional[CompositeSpec] = None
    scenes: Optional[ScenesSpec] = None
    cycles: CyclesSpec = CyclesSpec()  #: the Cycles backend's settings (renders.renderer: cycles)
    train: TrainSpec = TrainSpec()
    output: OutputSpec

    #: The spec file this was loaded from (not a YAML field).
    source: Optional[Path] = Field(None, exclude=True)

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @field_validator("objects")
    @classmethod
    def _unique(cls, objects):
        for key in ("id", "name"):
            values = [getattr(o, key) for o in objects]
            dup = sorted({v for v in values if values.count(v) > 1})
            if dup:
                raise ValueError(f"expected unique object {key}s, got {dup[0]!r} twice")
        return objects

    @property
    def base_dir(self) -> Path:
        return self.source.parent if self.source is not None else Path.cwd()

    def resolve(self, path: Path) -> Path:
        """An input path of this spec, made absolute against the spec file's folder."""
        return path if path.is_absolute() else (self.base_dir / path).resolve()

    @property
    def composite_viewpoints(self) -> ViewpointSpec:
        """The viewpoints of composites' rendered instances: ``composites.viewpoints``,
        or the renders' when it is not given."""
        comp = self.composites
        return comp.viewpoints if comp is not None and comp.viewpoints is not None else self.renders.viewpoints

    @property
    def composite_lighting(self) -> LightingSpec:
        """The lighting of composites' rendered instances: ``composites.lighting``,
        or the renders' when it is not given."""
        comp = self.composites
        return comp.lighting if comp is not None and comp.lighting is not None else self.renders.lighting

    @property
    def composite_materials(self) -> MaterialSpec:
        """The material ranges of composites' rendered instances: ``composites.materials``,
        or the renders' when it is not given."""
        comp = self.composites
        return comp.materials if comp is not None and comp.materials is not None else self.renders.materials

    def to_dict(self) -> dict[str, Any]:
        """The resolved spec as plain data, every field (paths as written), as
        saved with the output; :func:`spec_hash` decides what of it counts."""
        return self.model_dump(mode="json", by_alias=True)
