"""What decides a data set's samples, as one digest: :func:`spec_hash` of a
spec (the saved spec less what changes no sample) and its assets' digests.
The same spec, files and seed give the same hash on every machine (canonical
JSON, file digests); a rerun with the same hash resumes, another is refused.
Re-exported by :mod:`pvnet_data.spec`."""

from __future__ import annotations

import hashlib
import json
from typing import Any

from pvnet_data.spec.cycles import CyclesSpec
from pvnet_data.spec.scenes import MaterialSpec

__all__ = ["LATER_OPTIONS", "NOT_HASHED_CYCLES", "canonical_json", "spec_hash"]


#: (section, option, default) of options added after data sets were made:
#: :func:`spec_hash` leaves them out where they hold their default, so that the
#: spec hashes of data sets made before an option existed stay what they were
#: (a spec without one means its default).
LATER_OPTIONS = (("renders", "shading", "pbr"), ("renders", "renderer", "pyrender"), ("composites", "pool", None),
                 (None, "scenes", None), ("renders", "materials", MaterialSpec().model_dump(mode="json")),
                 ("composites", "materials", None), (None, "cycles", CyclesSpec().model_dump(mode="json")),
                 ("renders.lighting", "environment", 0.0), ("composites.lighting", "environment", 0.0))


def canonical_json(data: Any) -> str:
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


#: Fields that never change a sample: ``cycles.threads`` (how many cores Blender
#: uses; the pixels are the same, so a resume with another count is the same job).
NOT_HASHED_CYCLES = ("threads",)


def _drop_what_decides_no_sample(content: dict) -> None:
    """Remove from the saved spec ``content`` what does not decide a sample:
    the ``cycles:`` section unless ``renders.renderer`` is ``cycles`` (it then
    counts as absent, as it was before the backend existed), and the Cycles
    settings of :data:`NOT_HASHED_CYCLES` (set to their defaults, so that a spec
    that changed only them hashes as one at the defaults)."""
    cycles = content.get("cycles")
    if not isinstance(cycles, dict):
        return
    if content.get("renders", {}).get("renderer") != "cycles":
        content.pop("cycles")
        return
    default = CyclesSpec().model_dump(mode="json")
    for key in NOT_HASHED_CYCLES:
        cycles[key] = default[key]


def spec_hash(spec, asset_digests: dict[str, str]) -> str:
    """Hash of everything that decides the samples: the spec (without the output
    folder, which only says where they go, and the training settings, which do
    not touch the data) and the digests of its assets; options of
    :data:`LATER_OPTIONS` at their defaults count as absent."""
    content = spec.to_dict()
    _drop_what_decides_no_sample(content)
    for section, key, default in LATER_OPTIONS:
        where = content
        for name in section.split(".") if section else ():
            where = where.get(name) if isinstance(where, dict) else None
        if isinstance(where, dict) and key in where and where[key] == default:
            del where[key]
    content["output"] = {k: v for k, v in content["output"].items() if k != "dir"}
    content.pop("train", None)
    blob = canonical_json({"spec": content, "assets": asset_digests})
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
