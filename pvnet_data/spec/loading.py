"""Reading a spec file: YAML loaded once, ``--set a.b=value`` overrides applied,
and everything validated (unknown keys, types, ranges, files) into a
:class:`~pvnet_data.spec.DatasetSpec`. Every problem becomes a :class:`SpecError`
naming the file, the field path and what was expected.

Input paths (meshes, background folders) are relative to the spec file; the
output folder is relative to the working directory, as on the command line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from pvnet_data.errors import SpecError, validation_field, validation_message
from pvnet_data.spec.bop import expand_bop_objects
from pvnet_data.spec.dataset import SCHEMA_VERSION, DatasetSpec
from pvnet_data.spec.objects import MESH_SUFFIXES
from pvnet_data.spec.overrides import apply_overrides, override_of

__all__ = ["parse_spec", "load_spec", "field_range"]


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
