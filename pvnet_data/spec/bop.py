"""Objects from a BOP ``models/`` folder: ``objects: {bop_models: DIR, ids:
[...]}`` in a spec stands for the list of those objects, each with its mesh
(``obj_{id:06d}.ply``, e.g. ``obj_000001.ply``, millimetres), its symmetries from ``models_info.json``
(BOP's own format, translations in mm: the mesh's units), ``symmetric`` when
it has any, and its name from a pvnet-data export's ``pvnet_data_objects.json``
beside the folder when there is one (else ``obj_{id:06d}``). The expanded list
is what is validated, saved and hashed, so a spec written either way means
the same objects.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pvnet_data.errors import SpecError

__all__ = ["expand_bop_objects"]

#: Names and ``symmetric`` flags a pvnet-data BOP export keeps beside models/.
OBJECTS_SIDE_FILE = "pvnet_data_objects.json"


def _read_json(path: Path, file: Path | None, field: str):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError(file, field, f"expected a BOP models folder with models_info.json, {path} does not exist") \
            from None
    except (OSError, ValueError) as exc:
        raise SpecError(file, field, f"cannot read {path} ({exc})") from None


def expand_bop_objects(data: dict[str, Any], file: Path | None) -> dict[str, Any]:
    """``data`` (a spec's YAML) with ``objects: {bop_models, ids}`` replaced by
    the list of objects it stands for; ``data`` as it is otherwise."""
    objects = data.get("objects")
    if not isinstance(objects, dict):
        return data
    unknown = set(objects) - {"bop_models", "ids", "names"}
    if unknown or "bop_models" not in objects:
        raise SpecError(file, "objects", "expected a list of objects, or {bop_models: DIR, ids: [...]} (a BOP "
                                         f"models folder), got the keys {sorted(objects)}")
    written = Path(str(objects["bop_models"]))
    folder = written if written.is_absolute() or file is None else Path(file).resolve().parent / written
    info = _read_json(folder / "models_info.json", file, "objects.bop_models")
    if not isinstance(info, dict) or not all(str(k).isdigit() for k in info):
        raise SpecError(file, "objects.bop_models", f"{folder / 'models_info.json'}: expected BOP's object ids as "
                                                    "keys")
    available = sorted(int(k) for k in info)
    ids = objects.get("ids", available)  # left out (or null): every object of the folder
    if ids is None:
        ids = available
    if not isinstance(ids, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in ids):
        raise SpecError(file, "objects.ids", f"expected a list of object ids, got {ids!r}")
    if not ids:
        raise SpecError(file, "objects.ids", f"expected at least one object id, got an empty list (leave ids out "
                                             f"for every object of {folder / 'models_info.json'}: {available})")
    repeated = sorted({i for i in ids if ids.count(i) > 1})
    if repeated:
        raise SpecError(file, "objects.ids", f"objects {repeated} are listed more than once")
    missing = [i for i in ids if i not in available]
    if missing:
        raise SpecError(file, "objects.ids", f"objects {missing} are not in {folder / 'models_info.json'} "
                                             f"(it has {available})")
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
        obj = {"id": i, "name": named.get("name", f"obj_{i:06d}"), "mesh": str(written / f"obj_{i:06d}.ply"),
               "units": "mm", "symmetric": bool(named.get("symmetric", bool(symmetries)))}
        if symmetries:
            obj["symmetries"] = symmetries
        expanded.append(obj)
    return {**data, "objects": expanded}
