"""``objects: {bop_models: DIR, ids: [...]}`` (pvnet_data.spec.bop): expanded to
the objects of a BOP models folder, written by hand here as BOP's format
describes it (models_info.json keyed by object id, obj_{id:06d}.ply in mm,
symmetries as 4x4 row-major transforms and axes); what does not fit is named.
Distractors from a BOP models folder (composites' and scenes'): checked against
the folder, each error naming the spec file and the field, ids filled in, and
no trace in the saved spec of a spec that does not use them."""

from __future__ import annotations

import json

import pytest

from pvnet_data.errors import SpecError
from pvnet_data.spec import load_spec, spec_hash
from pvnet_data.spec.bop import OBJECTS_SIDE_FILE, expand_bop_objects, ply_texture_name

FLIP = [-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]  # a half turn about z


@pytest.fixture
def models(tmp_path):
    folder = tmp_path / "bop" / "models"
    folder.mkdir(parents=True)
    info = {"1": {"diameter": 100.0},
            "5": {"diameter": 50.0, "symmetries_discrete": [FLIP]},
            "7": {"diameter": 80.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}}
    (folder / "models_info.json").write_text(json.dumps(info))
    return folder


def test_every_object_of_the_folder_when_ids_are_left_out(models, tmp_path):
    spec_file = tmp_path / "spec.yaml"  # the folder is written relative to the spec file
    out = expand_bop_objects({"name": "x", "objects": {"bop_models": "bop/models"}}, spec_file)
    assert out["name"] == "x"
    assert out["objects"] == [
        {"id": 1, "name": "obj_000001", "mesh": "bop/models/obj_000001.ply", "units": "mm", "symmetric": False},
        {"id": 5, "name": "obj_000005", "mesh": "bop/models/obj_000005.ply", "units": "mm", "symmetric": True,
         "symmetries": {"discrete": [[float(v) for v in FLIP]]}},
        {"id": 7, "name": "obj_000007", "mesh": "bop/models/obj_000007.ply", "units": "mm", "symmetric": True,
         "symmetries": {"continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}},
    ]


def test_ids_in_their_order_and_names_from_a_pvnet_data_export(models, tmp_path):
    (models.parent / OBJECTS_SIDE_FILE).write_text(json.dumps(
        {"objects": {"7": {"name": "can", "symmetric": False}, "1": {"name": "duck"}}}))
    out = expand_bop_objects({"objects": {"bop_models": str(models), "ids": [7, 1]}}, None)
    assert [(o["id"], o["name"], o["symmetric"]) for o in out["objects"]] == [(7, "can", False), (1, "duck", False)]
    assert out["objects"][0]["mesh"] == str(models / "obj_000007.ply")  # an absolute folder as it is


def test_a_list_of_objects_is_left_as_it_is():
    data = {"objects": [{"id": 1}]}
    assert expand_bop_objects(data, None) is data


@pytest.mark.parametrize("objects, field, words", [
    ({"bop_models": "bop/models", "colour": 1}, "objects", "expected a list of objects, or {bop_models: DIR"),
    ({"ids": [1]}, "objects", "got the keys ['ids']"),
    ({"bop_models": "nowhere"}, "objects.bop_models", "expected a BOP models folder with models_info.json"),
    ({"bop_models": "bop/models", "ids": "1"}, "objects.ids", "expected a list of object ids, got '1'"),
    ({"bop_models": "bop/models", "ids": [True]}, "objects.ids", "expected a list of object ids"),
    ({"bop_models": "bop/models", "ids": []}, "objects.ids", "expected at least one object id"),
    ({"bop_models": "bop/models", "ids": [5, 1, 5]}, "objects.ids", "objects [5] are listed more than once"),
    ({"bop_models": "bop/models", "ids": [1, 2, 3]}, "objects.ids", "objects [2, 3] are not in"),
])
def test_what_does_not_fit_is_named(models, tmp_path, objects, field, words):
    with pytest.raises(SpecError) as e:
        expand_bop_objects({"objects": objects}, tmp_path / "spec.yaml")
    assert e.value.field == field and words in str(e.value), str(e.value)


def test_a_models_info_that_is_not_keyed_by_ids_is_named(models, tmp_path):
    (models / "models_info.json").write_text(json.dumps({"duck": {}}))
    with pytest.raises(SpecError, match="expected BOP's object ids as keys"):
        expand_bop_objects({"objects": {"bop_models": str(models)}}, None)
    (models / "models_info.json").write_text("{not json")
    with pytest.raises(SpecError, match="cannot read .*models_info.json"):
        expand_bop_objects({"objects": {"bop_models": str(models)}}, None)


# --- distractors: {bop_models: DIR, ids: [...]} in composites and scenes ------------------------------------------

def _distractors_spec(write_spec, name="bop.yaml", **distractors):
    """A tiny spec whose composites and scenes both draw distractors as given."""
    return write_spec(name, composites={"count": 2, "distractors": distractors},
                      scenes={"count": 1, "distractors": distractors})


@pytest.fixture
def tiny_bop(tmp_path):
    """tmp_path/bop/models: tests/tiny_bop.py's folder (a vertex-coloured and a textured box)."""
    from tiny_bop import write_bop_models

    return write_bop_models(tmp_path / "bop" / "models")


def test_bop_distractors_resolve_against_the_spec_file_and_save_their_ids(write_spec, tiny_bop):
    spec = load_spec(_distractors_spec(write_spec, bop_models="bop/models", count=[1, 2]))
    for section in (spec.composites.distractors, spec.scenes.distractors):
        assert (section.dir, section.units, section.ids, section.count) == (None, "mm", (1, 2), (1, 2))
        assert spec.resolve(section.bop_models) == tiny_bop  # relative to the spec file, not the working folder
    saved = spec.to_dict()
    assert saved["composites"]["distractors"] == {"dir": None, "units": "mm", "bop_models": "bop/models",
                                                  "ids": [1, 2], "count": [1, 2]}
    # The ids filled in: ids left out and all of them listed are the same spec, saved and hashed alike.
    listed = load_spec(_distractors_spec(write_spec, "listed.yaml", bop_models="bop/models", ids=[1, 2],
                                         count=[1, 2]))
    assert listed.to_dict() == saved
    assert spec_hash(listed, {}) == spec_hash(spec, {})
    one = load_spec(_distractors_spec(write_spec, "one.yaml", bop_models="bop/models", ids=[2], count=[1, 2]))
    assert one.scenes.distractors.ids == (2,) and spec_hash(one, {}) != spec_hash(spec, {})


def test_specs_without_bop_distractors_save_no_bop_fields(write_spec, tmp_path):
    (tmp_path / "meshes").mkdir()
    spec = load_spec(write_spec(composites={"count": 2, "distractors": {"dir": "meshes", "units": "mm"}},
                                scenes={"count": 1}))
    assert spec.to_dict()["composites"]["distractors"] == {"dir": "meshes", "units": "mm", "count": [0, 2]}
    assert spec.to_dict()["scenes"]["distractors"] == {"dir": None, "units": "m", "count": [0, 0],
                                                       "primitives": [2, 4], "primitive_size_m": [0.03, 0.12]}


@pytest.mark.parametrize("section", ["composites", "scenes"])
@pytest.mark.parametrize("distractors, field, words", [
    ({"bop_models": "nowhere"}, "distractors.bop_models",
     "expected a BOP models folder with models_info.json, {tmp}/nowhere/models_info.json does not exist"),
    ({"bop_models": "bop/models", "ids": [2, 9]}, "distractors.ids",
     "objects [9] are not in {tmp}/bop/models/models_info.json (it has [1, 2])"),
    ({"bop_models": "bop/models", "ids": []}, "distractors.ids", "expected at least one object id"),
    ({"bop_models": "bop/models", "ids": "2"}, "distractors.ids", "expected a list of object ids, got '2'"),
    ({"bop_models": "bop/models", "dir": "bop"}, "distractors",
     "expected dir (a folder of meshes) or bop_models (a BOP models folder), not both"),
    ({"bop_models": "bop/models", "units": "m"}, "distractors",
     "units: expected none with bop_models (BOP models are in millimetres), got 'm'"),
    ({"dir": "bop", "ids": [1]}, "distractors", "ids: expected with bop_models only"),
])
def test_bad_bop_distractors_are_named(write_spec, tiny_bop, tmp_path, section, distractors, field, words):
    path = write_spec(**{section: {"count": 2, "distractors": distractors}})
    with pytest.raises(SpecError) as e:
        load_spec(path)
    assert str(e.value).startswith(f"{path}: {section}.{field}: {words.format(tmp=tmp_path)}"), str(e.value)


@pytest.mark.parametrize("section", ["composites", "scenes"])
def test_a_missing_ply_or_texture_of_a_bop_distractor_is_named(write_spec, tiny_bop, section):
    (tiny_bop / "obj_000002.png").unlink()
    path = write_spec(**{section: {"count": 2, "distractors": {"bop_models": "bop/models", "ids": [1]}}})
    load_spec(path)  # object 1 has vertex colours: no texture to miss
    path = write_spec(**{section: {"count": 2, "distractors": {"bop_models": "bop/models"}}})
    with pytest.raises(SpecError) as e:
        load_spec(path)
    assert str(e.value) == (f"{path}: {section}.distractors.bop_models: expected the texture obj_000002.png that "
                            f"obj_000002.ply names (comment TextureFile), {tiny_bop / 'obj_000002.png'} does not "
                            "exist")
    (tiny_bop / "obj_000001.ply").unlink()
    with pytest.raises(SpecError) as e:
        load_spec(path)
    assert str(e.value) == (f"{path}: {section}.distractors.bop_models: expected obj_000001.ply (object 1 of "
                            f"models_info.json), {tiny_bop / 'obj_000001.ply'} does not exist")


def test_a_missing_texture_of_a_bop_object_is_named(tiny_bop, tmp_path):
    """objects: {bop_models}: a ply naming a texture that is not there is refused (trimesh would load the
    object untextured and only log it); a missing ply is left to the objects' own mesh check."""
    spec_file = tmp_path / "spec.yaml"
    out = expand_bop_objects({"objects": {"bop_models": "bop/models"}}, spec_file)
    assert [o["mesh"] for o in out["objects"]] == ["bop/models/obj_000001.ply", "bop/models/obj_000002.ply"]
    (tiny_bop / "obj_000002.png").unlink()
    with pytest.raises(SpecError) as e:
        expand_bop_objects({"objects": {"bop_models": "bop/models"}}, spec_file)
    assert str(e.value) == (f"{spec_file}: objects.bop_models: expected the texture obj_000002.png that "
                            f"obj_000002.ply names (comment TextureFile), {tiny_bop / 'obj_000002.png'} does not "
                            "exist")
    assert expand_bop_objects({"objects": {"bop_models": "bop/models", "ids": [1]}}, spec_file)["objects"][0]["id"] == 1


def test_a_bad_bop_distractor_set_on_the_command_line_names_the_option(named_both_ways, tiny_bop):
    named_both_ways("composites={count: 2, distractors: {bop_models: bop/models, ids: [3]}}",
                    "composites.distractors.ids", "objects [3] are not in")


def test_the_texture_a_ply_names_is_read_from_its_header(tiny_bop, tmp_path):
    assert ply_texture_name(tiny_bop / "obj_000002.ply") == "obj_000002.png"
    assert ply_texture_name(tiny_bop / "obj_000001.ply") is None
    binary = tmp_path / "binary.ply"  # a binary PLY's header is text too
    binary.write_bytes(b"ply\nformat binary_little_endian 1.0\ncomment TextureFile maps/wood.jpg\n"
                       b"element vertex 0\nend_header\n\xff\xfe comment TextureFile not/this.png\n")
    assert ply_texture_name(binary) == "maps/wood.jpg"
