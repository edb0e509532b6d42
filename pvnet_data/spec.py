"""Dataset spec files: YAML loaded once into frozen, typed objects.

``load_spec(path, overrides)`` reads a recipe, applies ``--set a.b=value``
overrides, validates everything (unknown keys, types, ranges, files) and
returns a :class:`DatasetSpec`. Every problem becomes a :class:`SpecError`
naming the file, the field path and what was expected. The fields are
documented in ``docs/spec.md``.

Input paths (meshes, background folders) are relative to the spec file; the
output folder is relative to the working directory, as on the command line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, Optional

import numpy as np
import yaml
from pydantic import (AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, field_validator,
                      model_validator)

from pvnet_data.errors import SpecError, validation_field, validation_message
from pvnet_data.overrides import apply_overrides, override_of
from pvnet_data.spec_bop import expand_bop_objects
from pvnet_data.spec_cycles import CyclesSpec
from pvnet_data.spec_hashing import LATER_OPTIONS, canonical_json, spec_hash  # noqa: F401  (the spec's API)
from pvnet_data.spec_scenes import MaterialSpec, ScenesSpec
from pvnet_data.spec_types import _Frozen, _range

SCHEMA_VERSION = 1


class ContinuousSymmetry(_Frozen):
    axis: tuple[float, float, float]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @field_validator("axis")
    @classmethod
    def _unit(cls, axis):
        n = sum(a * a for a in axis) ** 0.5
        if n < 1e-9:
            raise ValueError("expected a non-zero axis")
        return tuple(a / n for a in axis)


class SymmetrySpec(_Frozen):
    """As BOP's models_info.json: 4x4 row-major transforms (translation in the
    mesh's units), and axes of continuous symmetry."""

    discrete: tuple[tuple[float, ...], ...] = ()
    continuous: tuple[ContinuousSymmetry, ...] = ()

    @field_validator("discrete")
    @classmethod
    def _rigid(cls, mats):
        for m in mats:
            if len(m) != 16:
                raise ValueError(f"expected 16 numbers (a 4x4 row-major transform), got {len(m)}")
            T = np.asarray(m, float).reshape(4, 4)
            if not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-4) or not np.allclose(T[3], [0, 0, 0, 1]):
                raise ValueError("expected a rigid transform: an orthonormal rotation and a last row 0 0 0 1")
        return mats


class ObjectSpec(_Frozen):
    id: int = Field(ge=1, le=65535, description="object id, as BOP's obj_id")
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    mesh: Path
    units: Literal["m", "cm", "mm"]
    symmetric: bool = False
    symmetries: Optional[SymmetrySpec] = None


class KeypointSpec(_Frozen):
    count: int = Field(8, ge=1, le=64)
    surface_samples: int = Field(20000, ge=100, le=2_000_000)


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

#: Mesh files that trimesh reads and the spec accepts (objects, distractors).
MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".stl", ".off")


class RenderSpec(_Frozen):
    count: int = Field(ge=0, le=10_000_000, description="renders per object")
    viewpoints: ViewpointSpec = ViewpointSpec()
    lighting: LightingSpec = LightingSpec()
    shading: Literal[SHADINGS] = "pbr"
    renderer: Literal[RENDERERS] = "pyrender"
    #: Per-render material ranges; the default changes nothing (the mesh's own).
    materials: MaterialSpec = MaterialSpec()


BLEND_MODES = ("none", "gaussian", "box", "motion", "poisson")


class DistractorSpec(_Frozen):
    dir: Optional[Path] = None
    units: Literal["m", "cm", "mm"] = "m"
    count: _range(0, 16, integer=True) = (0, 2)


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


class AugmentSpec(_Frozen):
    crop_scale: _range(0.05, 20) = (0.8, 1.2)
    rotate_deg: _range(-180, 180) = (-30.0, 30.0)
    rotate_p: float = Field(0.5, ge=0.0, le=1.0)
    color_jitter: tuple[float, float, float, float] = (0.1, 0.1, 0.05, 0.05)
    color_p: float = Field(0.5, ge=0.0, le=1.0)
    blur_sigma: _range(0, 20) = (0.5, 1.5)
    blur_p: float = Field(0.3, ge=0.0, le=1.0)


class TrainSpec(_Frozen):
    data: tuple[str, ...] = ("renders", "composites")
    val: tuple[str, ...] = ()
    val_fraction: float = Field(0.0, ge=0.0, lt=1.0)
    epochs: int = Field(200, ge=1, le=100000)
    batch_size: int = Field(32, ge=1, le=4096)
    lr: float = Field(1e-3, gt=0.0)
    lr_step_epochs: int = Field(20, ge=1)
    lr_gamma: float = Field(0.5, gt=0.0, le=1.0)
    weight_decay: float = Field(0.0, ge=0.0)
    input_size: tuple[int, int] = (256, 256)
    steps_per_epoch: Optional[int] = Field(None, ge=1)
    val_every: int = Field(1, ge=1)
    val_samples: int = Field(200, ge=1)
    val_pose_samples: int = Field(20, ge=0)
    log_every: int = Field(20, ge=1)
    workers: int = Field(2, ge=0, le=64)
    seed: int = Field(0, ge=0)
    backbone_weights: Optional[Path] = None
    amp: bool = True
    augment: AugmentSpec = AugmentSpec()

    @field_validator("input_size")
    @classmethod
    def _size(cls, hw):
        if min(hw) < 32 or any(v % 8 for v in hw):
            raise ValueError(f"expected [height, width], each a multiple of 8 and at least 32, got {list(hw)}")
        return hw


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


def parse_spec(data: Any, file: Path | None = None) -> DatasetSpec:
    """Validate spec data (already loaded from YAML) into a :class:`DatasetSpec`."""
    if not isinstance(data, dict):
        raise SpecError(file, "", f"expected a mapping of spec fields at the top level, got {type(data).__name__}")
    if "schema" not in data:
        raise SpecError(file, "schema", f"missing; expected 'schema: {SCHEMA_VERSION}' as the first line")
    if data["schema"] != SCHEMA_VERSION:
        raise SpecError(file, "schema", f"expected schema version {SCHEMA_VERSION}, got {data['schema']!r}"
                        " (this pvnet-data reads schema 1 only)")
    data = expand_bop_objects(data, file)  # objects: {bop_models: DIR} stands for the list of its objects
    try:
        spec = DatasetSpec.model_validate({**data, "source": file.resolve() if file else None})
    except ValidationError as exc:
        err = exc.errors()[0]
        raise SpecError(file, validation_field(err["loc"]), validation_message(err)) from None
    _check_files(spec, file)
    _check_scene_files(spec, file)
    return spec


def _check_files(spec: DatasetSpec, file: Path | None) -> None:
    for i, obj in enumerate(spec.objects):
        path = spec.resolve(obj.mesh)
        if not path.is_file():
            raise SpecError(file, f"objects[{i}].mesh", f"expected a mesh file, {path} does not exist")
        if path.suffix.lower() not in MESH_SUFFIXES:
            raise SpecError(file, f"objects[{i}].mesh", f"expected a mesh file ({', '.join(MESH_SUFFIXES)}), "
                                                        f"got {path.name}")
    if spec.backgrounds.dir is not None:
        path = spec.resolve(spec.backgrounds.dir)
        if not path.is_dir():
            raise SpecError(file, "backgrounds.dir", f"expected a folder of photos, {path} is not a folder")
    comp = spec.composites
    if comp is not None:
        if comp.distractors.dir is not None:
            path = spec.resolve(comp.distractors.dir)
            if not path.is_dir():
                raise SpecError(file, "composites.distractors.dir", f"expected a folder of meshes, {path} is not a folder")
        if comp.source != "render":
            path = spec.resolve(Path(comp.source))
            if not (path / "dataset.json").is_file() and not (path.parent / "dataset.json").is_file():
                raise SpecError(file, "composites.source", "expected 'render' or a pvnet-data data set folder "
                                f"(or one of its parts) to cut instances from; {path} is neither")


def _check_scene_files(spec: DatasetSpec, file: Path | None) -> None:
    scenes = spec.scenes
    if scenes is None:
        return
    for field, folder, what in (("scenes.room.textures_dir", scenes.room.textures_dir, "texture images"),
                                ("scenes.distractors.dir", scenes.distractors.dir, "meshes")):
        if folder is not None and not spec.resolve(folder).is_dir():
            raise SpecError(file, field, f"expected a folder of {what}, {spec.resolve(folder)} is not a folder")


def load_spec(path: str | Path, overrides: list[str] | None = None) -> DatasetSpec:
    """Read, override and validate the spec file at ``path``."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SpecError(path, "", "spec file not found") from None
    except OSError as exc:
        raise SpecError(path, "", f"cannot read the spec file ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        raise SpecError(path, "", f"{where}not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if not isinstance(data, dict):
        return parse_spec(data, path)
    overrides = list(overrides or [])
    data = apply_overrides(data, overrides, path)
    try:
        return parse_spec(data, path)
    except SpecError as exc:
        item = override_of(exc.field, overrides)
        if item is None:
            raise
        raise SpecError(None, f"--set {item}", f"{exc.message} (it sets {exc.field or 'a field'} of {path})") from None


def field_range(model: type[BaseModel], name: str) -> tuple[float | None, float | None]:
    """The inclusive bounds ``(ge, le)`` a spec field allows (None: unbounded),
    so that a command-line option of the same meaning checks the same range."""
    lo = hi = None
    for m in model.model_fields[name].metadata:
        lo = getattr(m, "ge", lo)
        hi = getattr(m, "le", hi)
    return lo, hi
