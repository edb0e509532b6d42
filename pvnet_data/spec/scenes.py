"""The ``scenes:`` section of a spec: physically placed scenes (objects
dropped by physics into a textured room, lit with shadows, many views per
scene), and the material ranges every part may draw from. Documented in
``docs/spec.md``; the part is :mod:`pvnet_data.generation.scenes`.

The defaults follow BlenderProc's public ``bop_challenge`` scripts where
pyrender can: a 2 x 2 m room of one random texture, a ceiling light and a
spot light on a shell around the objects (BlenderProc's point light; pyrender
casts shadows from directional and spot lights only), cameras on a shell
0.35 to 1.5 m from a point among the targets at 5 to 89 degrees of elevation,
rolled by up to 45 degrees, no object nearer than 0.3 m, roughness drawn in
[0, 1] per object.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

from pydantic import Field, model_validator

from pvnet_data.spec.bop import DistractorSource
from pvnet_data.spec.types import _Frozen, _range

__all__ = ["MaterialSpec", "SceneRoomSpec", "SceneLightsSpec", "SceneCameraSpec", "SceneDistractorSpec",
           "ScenesSpec"]


class MaterialSpec(_Frozen):
    """Per-instance material ranges. The defaults change nothing: the mesh's
    own colours and pyrender's default surface."""

    #: Each colour channel of the base colour times U(1 - j, 1 + j) (clipped to 1).
    color_jitter: float = Field(0.0, ge=0.0, le=1.0)
    #: Roughness drawn in this range; None keeps the mesh's material's.
    roughness: Optional[_range(0, 1)] = None
    #: Metallic drawn in this range; None keeps the mesh's material's.
    metallic: Optional[_range(0, 1)] = None

    @property
    def is_default(self) -> bool:
        return self.color_jitter == 0.0 and self.roughness is None and self.metallic is None


class SceneRoomSpec(_Frozen):
    size_m: float = Field(2.0, ge=0.3, le=50.0, description="side of the square floor")
    height_m: float = Field(2.0, ge=0.3, le=50.0, description="height of the walls and the ceiling")
    texture_tile_m: float = Field(0.5, ge=0.01, le=50.0, description="one repeat of the texture on the surfaces")
    #: Where the surfaces' texture comes from: a folder of images; None: the
    #: spec's background photos (``backgrounds.dir``), or procedural ones when it has none.
    textures_dir: Optional[Path] = None


class SceneLightsSpec(_Frozen):
    ceiling_intensity: _range(0, 100) = (2.0, 4.0)  #: a directional light straight down, as the ceiling's
    ceiling_color: _range(0, 1) = (0.5, 1.0)  #: each channel drawn in this range (BlenderProc's U(0.5, 1))
    spots: _range(0, 4, integer=True) = (1, 1)  #: spot lights on a shell around the point of interest
    spot_distance_m: _range(0.05, 50) = (1.0, 1.5)
    spot_elevation_deg: _range(0, 90) = (5.0, 89.0)
    spot_intensity: _range(0, 1000) = (2.0, 6.0)  #: the irradiance it gives the point of interest
    spot_cone_deg: float = Field(45.0, gt=1.0, lt=90.0)  #: the cone's half angle
    ambient: _range(0, 1) = (0.1, 0.3)
    shadows: bool = True  #: shadow maps of the ceiling and spot lights


class SceneCameraSpec(_Frozen):
    distance_m: _range(0.01, 50) = (0.35, 1.5)  #: from the point of interest
    elevation_deg: _range(-90, 90) = (5.0, 89.0)
    azimuth_deg: _range(-360, 720) = (0.0, 360.0)
    inplane_deg: _range(-180, 180) = (-45.0, 45.0)
    #: No object's hull nearer to the camera than this (BlenderProc's 0.3 m).
    min_distance_m: float = Field(0.3, ge=0.0, le=50.0)
    #: Views drawn again when the camera leaves the room, comes too near, or sees
    #: no target; after this many the sample is skipped (counted in ``inspect``).
    max_redraws: int = Field(50, ge=0, le=10_000)


class SceneDistractorSpec(DistractorSource):
    """``scenes.distractors``: meshes dropped with the objects, never annotated,
    as composites' (``dir`` and ``units``, or ``bop_models`` and ``ids``), and primitives."""

    count: _range(0, 64, integer=True) = (0, 0)  #: of those meshes, per scene
    primitives: _range(0, 64, integer=True) = (2, 4)  #: boxes, cylinders, spheres and cones per scene
    primitive_size_m: _range(0.005, 5) = (0.03, 0.12)


class ScenesSpec(_Frozen):
    count: int = Field(ge=0, le=1_000_000, description="scenes")
    views: int = Field(10, ge=1, le=10_000, description="camera views (samples) per scene")
    instances: _range(1, 32, integer=True) = (1, 1)  #: instances of each object per scene
    distractors: SceneDistractorSpec = SceneDistractorSpec()
    #: ``drop``: dropped from random poses and simulated until at rest (pybullet);
    #: ``upright``: stood on a stable face, at random places and yaws, no physics.
    placement: Literal["drop", "upright"] = "drop"
    min_gap_m: float = Field(0.01, ge=0.0, le=10.0, description="between footprints, upright")
    spawn_size_m: Optional[float] = Field(None, gt=0.0, le=50.0, description="side of the square objects drop "
                                                                             "into; None: half the room")
    room: SceneRoomSpec = SceneRoomSpec()
    lights: SceneLightsSpec = SceneLightsSpec()
    cameras: SceneCameraSpec = SceneCameraSpec()
    materials: MaterialSpec = MaterialSpec(color_jitter=0.1, roughness=(0.0, 1.0), metallic=(0.0, 0.2))
    #: Targets showing less than this share of their silhouette are not annotated.
    min_visib_fract: float = Field(0.0, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _spawn_inside_the_room(self):
        if self.spawn_size_m is not None and self.spawn_size_m > self.room.size_m:
            raise ValueError(f"spawn_size_m: expected at most room.size_m ({self.room.size_m}), "
                             f"got {self.spawn_size_m}")
        return self

    @property
    def spawn_side_m(self) -> float:
        return self.spawn_size_m if self.spawn_size_m is not None else self.room.size_m / 2
