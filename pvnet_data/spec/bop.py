"""Objects and distractors from a BOP ``models/`` folder (``models_info.json``
keyed by object id, ``obj_{id:06d}.ply`` beside it, e.g. ``obj_000001.ply``,
in millimetres, with vertex colours or a texture its header names).

``objects: {bop_models: DIR, ids: [...]}`` in a spec stands for the list of
those objects, each with its mesh, its symmetries from ``models_info.json``
(BOP's own format, translations in mm: the mesh's units), ``symmetric`` when
it has any, and its name from a pvnet-data export's ``pvnet_data_objects.json``
beside the folder when there is one (else ``obj_{id:06d}``). The expanded list
is what is validated, saved and hashed, so a spec written either way means
the same objects.

``composites.distractors`` and ``scenes.distractors`` take ``{bop_models: DIR,
ids: [...]}`` too (:class:`DistractorSource`), instead of ``dir``: their ids
are checked against the folder (``models_info.json``, each ply, each texture
a ply names) and filled in when left out, so that they too mean the same
distractors written either way.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal, Optional

from pydantic import Field, model_serializer, model_validator

from pvnet_data.errors import SpecError
from pvnet_data.spec.types import _Frozen

__all__ = ["expand_bop_objects", "DistractorSource", "bop_model_file", "ply_texture_name", "read_models_info",
           "OBJECTS_SIDE_FILE", "DISTRACTOR_SECTIONS"]

#: Names and ``symmetric`` flags a pvnet-data BOP export keeps beside models/.
OBJECTS_SIDE_FILE = "pvnet_data_objects.json"
#: The spec's sections whose ``distractors`` may be a BOP models folder.
DISTRACTOR_SECTIONS = ("composites", "scenes")
ONE_SOURCE = "expected dir (a folder of meshes) or bop_models (a BOP models folder), not both"


class DistractorSource(_Frozen):
    """What distractors are drawn from (composites' and scenes'): the meshes
    under ``dir`` (searched recursively, in ``units``), or the objects ``ids``
    of the BOP models folder ``bop_models`` (None: all of them; millimetres,
    so ``units`` is ``mm``). The BOP fields are left out of the saved spec
    when unused, so that a spec without them saves and hashes as before."""

    dir: Optional[Path] = None
    units: Literal["m", "cm", "mm"] = "m"
    bop_models: Optional[Path] = None
    ids: Optional[tuple[Annotated[int, Field(ge=1, le=65535)], ...]] = None

    @model_validator(mode="before")
    @classmethod
    def _millimetres(cls, data):
        if isinstance(data, dict) and data.get("bop_models") is not None:
            if data.get("units", "mm") != "mm":
                raise ValueError(f"units: expected none with bop_models (BOP models are in millimetres), got "
                                 f"{data['units']!r}")
            data = {**data, "units": "mm"}
        return data

    @model_validator(mode="after")
    def _one_source(self):
        if self.dir is not None and self.bop_models is not None:
            raise ValueError(ONE_SOURCE)
        if self.ids is not None and self.bop_models is None:
            raise ValueError("ids: expected with bop_models only (which objects of a BOP models folder); dir "
                             "takes every mesh under it")
        return self

    @model_serializer(mode="wrap")
    def _without_unused_bop_fields(self, handler):
        out = handler(self)
        if self.bop_models is None:
            out.pop("bop_models", None)
            out.pop("ids", None)
        return out


def bop_model_file(obj_id: int) -> str:
    """The name of object ``obj_id``'s mesh in a BOP models folder."""
    return f"obj_{obj_id:06d}.ply"


def ply_texture_name(path: Path) -> str | None:
    """The texture file a PLY's header names (``comment TextureFile NAME``, as
    YCB-V's models do; trimesh loads it from beside the PLY), or None."""
    with open(path, "rb") as f:
        for _, raw in zip(range(10_000), f):
            line = raw.decode("latin-1").strip()
            if line == "end_header":
                break
            if line.lower().startswith("comment") and "texturefile" in line.lower():
                return line[line.lower().index("texturefile") + len("texturefile"):].strip() or None
    return None


def _read_json(path: Path, file: Path | None, field: str):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError(file, field, f"expected a BOP models folder with models_info.json, {path} does not exist") \
            from None
    except (OSError, ValueError) as exc:
        raise SpecError(file, field, f"cannot read {path} ({exc})") from None


def read_models_info(folder: Path, file: Path | None = None, field: str = "bop_models") -> dict[str, Any]:
    """``folder``'s models_info.json, keyed by object ids; a SpecError naming
    ``file`` and ``field`` when it is missing, unreadable or not so keyed."""
    info = _read_json(folder / "models_info.json", file, field)
    if not isinstance(info, dict) or not all(str(k).isdigit() for k in info):
        raise SpecError(file, field, f"{folder / 'models_info.json'}: expected BOP's object ids as keys")
    return info


def _folder(written: Path, file: Path | None) -> Path:
    """A BOP models folder as a spec writes it, made absolute against the spec file."""
    return written if written.is_absolute() or file is None else Path(file).resolve().parent / written


def _checked_ids(ids, available: list[int], info_path: Path, file: Path | None, field: str) -> list[int]:
    """``ids`` as a spec gives them (None: every one of ``available``), checked."""
    if ids is None:
        return available
    if not isinstance(ids, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
        raise SpecError(file, field, f"expected a list of object ids, got {ids!r}")
    if not ids:
        raise SpecError(file, field, f"expected at least one object id, got an empty list (leave ids out "
                                     f"for every object of {info_path}: {available})")
    repeated = sorted({i for i in ids if ids.count(i) > 1})
    if repeated:
        raise SpecError(file, field, f"objects {repeated} are listed more than once")
    missing = [i for i in ids if i not in available]
    if missing:
        raise SpecError(file, field, f"objects {missing} are not in {info_path} (it has {available})")
    return ids


def _check_model_files(folder: Path, ids: list[int], file: Path | None, field: str, plies: bool = True) -> None:
    """Each object's ply in ``folder`` (unless ``plies`` is False: objects'
    meshes are checked where they load, naming their own field), and the
    texture a ply's header names (trimesh would load the mesh without it,
    untextured, and only log it), or a SpecError naming ``file`` and ``field``."""
    for i in ids:
        ply = folder / bop_model_file(i)
        if not ply.is_file() and not plies:
            continue
        if not ply.is_file():
            raise SpecError(file, field, f"expected {ply.name} (object {i} of models_info.json), {ply} does not "
                                         "exist")
        texture = ply_texture_name(ply)
        if texture is not None and not (folder / texture).is_file():
            raise SpecError(file, field, f"expected the texture {texture} that {ply.name} names (comment "
                                         f"TextureFile), {folder / texture} does not exist")


def expand_bop_objects(data: dict[str, Any], file: Path | None) -> dict[str, Any]:
    """``data`` (a spec's YAML) with ``objects: {bop_models, ids}`` replaced by
    the list of objects it stands for, and BOP distractor folders checked,
    their ids filled in (:func:`_expand_bop_distractors`); ``data`` as it is
    otherwise."""
    data = _expand_bop_distractors(data, file)
    objects = data.get("objects")
    if not isinstance(objects, dict):
        return data
    unknown = set(objects) - {"bop_models", "ids", "names"}
    if unknown or "bop_models" not in objects:
        raise SpecError(file, "objects", "expected a list of objects, or {bop_models: DIR, ids: [...]} (a BOP "
                                         f"models folder), got the keys {sorted(objects)}")
    written = Path(str(objects["bop_models"]))
    folder = _folder(written, file)
    info = read_models_info(folder, file, "objects.bop_models")
    ids = _checked_ids(objects.get("ids"), sorted(int(k) for k in info), folder / "models_info.json", file,
                       "objects.ids")
    _check_model_files(folder, ids, file, "objects.bop_models", plies=False)
    side = folder.parent / OBJECTS_SIDE_FILE
    names = json.loads(side.read_text()).get("objects", {}) if side.is_file() else {}
    expanded = []
    for i in ids:
        entry = info[str(i)]
        symmetries = {}
        if entry.get("symmetries_discrete"):
            symmetries["discrete"] = [list(map(float, m)) for m in entry["symmetries_discrete"]]
        if entry.get("symmetries_continuous"):
            symmetries["continuous"] = [{"axis": list(c["axis"]), "offset": list(c.get("offset", [0, 0, 0]))}
                                        for c in entry["symmetries_continuous"]]
        named = names.get(str(i), {})
        obj = {"id": i, "name": named.get("name", f"obj_{i:06d}"), "mesh": str(written / bop_model_file(i)),
               "units": "mm", "symmetric": bool(named.get("symmetric", bool(symmetries)))}
        if symmetries:
            obj["symmetries"] = symmetries
        expanded.append(obj)
    return {**data, "objects": expanded}


def _expand_bop_distractors(data: dict[str, Any], file: Path | None) -> dict[str, Any]:
    """``data`` with each ``composites.distractors`` and ``scenes.distractors``
    that names a BOP models folder checked against it (its models_info.json,
    the ids, each object's ply and the texture its header names) and its ids
    filled in when left out (every object of the folder)."""
    for section in DISTRACTOR_SECTIONS:
        part = data.get(section)
        given = part.get("distractors") if isinstance(part, dict) else None
        if not isinstance(given, dict) or given.get("bop_models") is None:
            continue
        field = f"{section}.distractors"
        if given.get("dir") is not None:
            raise SpecError(file, field, ONE_SOURCE)
        written = given["bop_models"]
        if not isinstance(written, str):
            raise SpecError(file, f"{field}.bop_models", f"expected the path of a BOP models folder, got {written!r}")
        folder = _folder(Path(written), file)
        info = read_models_info(folder, file, f"{field}.bop_models")
        ids = _checked_ids(given.get("ids"), sorted(int(k) for k in info), folder / "models_info.json", file,
                           f"{field}.ids")
        _check_model_files(folder, ids, file, f"{field}.bop_models")
        data = {**data, section: {**part, "distractors": {**given, "ids": list(ids)}}}
    return data
