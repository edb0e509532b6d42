"""``pvnet-data inspect`` (pvnet_data.reports.inspect): its counts against the
shards read directly with h5py, and damaged shards named, not summed."""

from __future__ import annotations

import json
import re
import shutil

import h5py
import numpy as np
import pytest
import yaml

from pvnet_data import render_dataset
from pvnet_data.errors import DatasetError
from pvnet_data.spec import load_spec

from conftest import tiny_spec_dict


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Renders and composites made by the real job with the ray-cast renderer."""
    pytest.importorskip("embreex", reason="the ray-cast renderer needs embreex (the test extra)")
    from raycast import RaycastFactory

    tmp = tmp_path_factory.mktemp("inspect")
    spec_file = tmp / "spec.yaml"
    spec_file.write_text(yaml.safe_dump(tiny_spec_dict(tmp / "ds", **{"renders.count": 9,
                                                                      "composites": {"count": 5}})))
    return render_dataset(load_spec(spec_file), RaycastFactory(), workers=1, progress=False)


def _direct(root, part):
    """(samples, shards, instances per obj_id, visib_fract) of a part, read with h5py."""
    shards = sorted((root / part).glob("*.h5"))
    count, per_obj, visib = 0, {}, []
    for path in shards:
        with h5py.File(path, "r") as f:
            count += len(f["kind"])
            for oid in f["instances/obj_id"][()]:
                per_obj[int(oid)] = per_obj.get(int(oid), 0) + 1
            visib.extend(f["instances/visib_fract"][()].tolist())
    return count, len(shards), per_obj, np.asarray(visib)


def test_counts_are_the_shards_own(dataset):
    from pvnet_data.reports.inspect import inspect_dataset

    text = inspect_dataset(dataset)
    manifest = json.loads((dataset / "dataset.json").read_text())
    assert f"spec hash {manifest['spec_hash']}" in text
    for part in ("renders", "composites"):
        count, shards, per_obj, visib = _direct(dataset, part)
        line = next(ln for ln in text.splitlines() if ln.startswith(f"part {part}:"))
        assert f"{count} sample{'s' if count != 1 else ''} in {shards} shard{'s' if shards != 1 else ''} of 4" in line
        block = text.split(f"part {part}:", 1)[1]
        assert ", ".join(f"{k}: {v}" for k, v in sorted(per_obj.items())) in block
        got = re.search(r"visib_fract min ([\d.]+) median ([\d.]+) max ([\d.]+)", block).groups()
        assert [float(g) for g in got] == pytest.approx([visib.min(), np.median(visib), visib.max()], abs=5e-4)
    assert text.splitlines()[-1] == "verify     every shard matches its checksum"


def test_a_damaged_shard_is_named_and_quick_skips_the_checksums(dataset, tmp_path):
    from pvnet_data.reports.inspect import inspect_dataset, summarize

    copy = tmp_path / "ds"
    shutil.copytree(dataset, copy)
    assert summarize(copy, verify=False)[0].splitlines()[-1].startswith("verify     skipped (--quick)")
    victim = sorted((copy / "renders").glob("*.h5"))[1]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte: the checksum differs, the file may still open
    victim.write_bytes(bytes(data))
    report, problems = summarize(copy)
    assert problems and all(victim.name in p for p in problems)
    with pytest.raises(DatasetError, match=re.escape(victim.name)):
        inspect_dataset(copy)


def test_a_part_of_scenes_shows_what_its_first_view_was_made_of(tmp_path):
    """Scenes of a PBR folder (upright: no physics; the ray-cast renderer):
    inspect names the first view's room texture and its maps, lights,
    ambient, materials and camera as its params hold them, and how often
    each texture was drawn; the params are read here with h5py."""
    pytest.importorskip("embreex", reason="the ray-cast renderer needs embreex (the test extra)")
    from pvnet_data.reports.inspect import inspect_dataset

    from pbr_sets import write_set
    from raycast import RaycastFactory

    write_set(tmp_path / "tex", "Bricks051", roughness=64, normal=(128, 128, 255))
    write_set(tmp_path / "tex", "Wood002", color=(20, 200, 30))
    spec = tiny_spec_dict(tmp_path / "ds", **{"renders.count": 0, "output.shard_size": 2})
    spec["scenes"] = {"count": 3, "views": 2, "placement": "upright", "room": {"size_m": 1.0, "height_m": 1.0,
                                                                                "textures_dir": "tex"},
                      "spawn_size_m": 0.4, "distractors": {"primitives": [2, 2]},
                      "cameras": {"distance_m": [0.35, 0.5], "elevation_deg": [35, 80], "min_distance_m": 0.15}}
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump(spec))
    root = render_dataset(load_spec(tmp_path / "spec.yaml"), RaycastFactory(), workers=1, progress=False)
    text = inspect_dataset(root)
    params = []
    for path in sorted((root / "scenes").glob("*.h5")):
        with h5py.File(path, "r") as f:
            params += [json.loads(p) for p in f["params"][()]]
    first = params[0]
    room = first["room_texture"]
    assert room["kind"] == "pbr" and first["texture"] == room["name"]
    assert (f"  scene 0 as drawn (every view's params hold its scene's draws): room texture {room['name']}: PBR set, "
            f"color {room['maps']['color']}") in text
    if room["name"] == "Bricks051":
        assert f"normal {room['maps']['normal']} (GL)" in text and f"roughness {room['maps']['roughness']}" in text
    assert f"; ambient {first['ambient']:.3f}" in text
    ceiling, *spots = first["lights"]
    assert (f"    light directional {ceiling['intensity']:.2f} lx colour "
            f"({', '.join(f'{c:.2f}' for c in ceiling['color'])}), towards (0.00, 0.00, -1.00)") in text
    for spot in spots:
        assert (f"cone 45.0 deg (drawn: {spot['distance_m']:.2f} m from the targets' centre, elevation "
                f"{spot['elevation_deg']:.1f}, azimuth {spot['azimuth_deg']:.1f} deg, irradiance "
                f"{spot['irradiance']:.2f})") in text
    distractors = [o for o in first["objects"] if o["obj_id"] is None]
    assert len(distractors) == 2
    for o in distractors:  # a primitive's draw: its kind, sizes and colour
        d = o["distractor"]
        sizes = [f"{k[:-2].replace('_', ' ')} {v:.3f} m" for k, v in d.items() if k.endswith("_m") and
                 not isinstance(v, list)] or [f"extents ({', '.join(f'{v:.3f}' for v in d['extents_m'])}) m"]
        assert (f"    object {o['name']} (distractor: {d['primitive']}, {', '.join(sizes)}, colour "
                f"{tuple(d['color'])}): colour x") in text
    for o in first["objects"]:
        if o["obj_id"] is None:
            continue
        assert (f"    object {o['name']} (obj_id {o['obj_id']}): colour x "
                f"({', '.join(f'{c:.3f}' for c in o['color_scale'])}), roughness {o['roughness']:.3f}, "
                f"metallic {o['metallic']:.3f}") in text
    assert (f"  its view 0: camera {first['distance_m']:.3f} m from scene object {first['target']}'s centre, "
            f"elevation {first['elevation_deg']:.1f}, azimuth {first['azimuth_deg']:.1f}, roll "
            f"{first['inplane_deg']:.1f} deg") in text
    per_scene = {p["scene"]: p["texture"] for p in params}
    counts = {name: list(per_scene.values()).count(name) for name in set(per_scene.values())}
    line = next(ln for ln in text.splitlines() if ln.startswith("  room textures drawn"))
    assert line.startswith(f"  room textures drawn ({len(counts)} texture{'s' if len(counts) != 1 else ''} over "
                           f"{len(per_scene)} scenes): ")
    for name, n in counts.items():
        assert f"{name} {n} scene{'s' if n != 1 else ''}" in line


def test_a_bop_distractor_is_named_by_its_folder_and_object():
    from pvnet_data.reports.inspect import _object

    o = {"name": "obj_000005", "obj_id": None, "color_scale": [1.0, 1.0, 1.0], "roughness": None, "metallic": 0.1,
         "distractor": {"bop_models": "tless/models", "obj_id": 5}}
    assert _object(o) == ("    object obj_000005 (distractor: obj_id 5 of tless/models): colour x (1.000, 1.000, "
                          "1.000), roughness the mesh's own, metallic 0.100")
