"""``objects: {bop_models: DIR, ids: [...]}`` (pvnet_data.spec.bop): expanded to
the objects of a BOP models folder, written by hand here as BOP's format
describes it (models_info.json keyed by object id, obj_{id:06d}.ply in mm,
symmetries as 4x4 row-major transforms and axes); what does not fit is named."""

from __future__ import annotations

import json

import pytest

from pvnet_data.errors import SpecError
from pvnet_data.spec.bop import OBJECTS_SIDE_FILE, expand_bop_objects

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
