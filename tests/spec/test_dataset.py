"""The whole spec, every section together (pvnet_data.spec.dataset): object
ids and names unique, the output's fields named, paths resolved against the
spec file's folder, composites falling back to the renders' settings, and the
saved spec whole."""

from __future__ import annotations

import shutil

import pytest

from pvnet_data.errors import SpecError
from pvnet_data.spec import load_spec, parse_spec

from conftest import DEMO_MESH, tiny_spec_dict


@pytest.mark.parametrize("override, field, words", [
    ("output.image_format=bmp", "output.image_format", "'jpg' or 'png'"),
    ("output.shard_size=0", "output.shard_size", "greater than or equal to 1"),
    ("output.jpeg_quality=101", "output.jpeg_quality", "less than or equal to 100"),
    ("seed=-1", "seed", "greater than or equal to 0"),
    ("objects=[]", "objects", "at least 1 item"),
])
def test_bad_fields_are_named(named_both_ways, override, field, words):
    named_both_ways(override, field, words)


@pytest.mark.parametrize("second, words", [
    ({"id": 1, "name": "b"}, "expected unique object ids, got 1 twice"),
    ({"id": 2, "name": "a"}, "expected unique object names, got 'a' twice"),
])
def test_object_ids_and_names_are_unique(write_spec, second, words):
    objs = [{"id": 1, "name": "a", "mesh": str(DEMO_MESH), "units": "m"},
            {**second, "mesh": str(DEMO_MESH), "units": "m"}]
    with pytest.raises(SpecError, match=rf"objects: {words}"):
        load_spec(write_spec(objects=objs))


def test_relative_mesh_paths_resolve_against_the_spec_file(tmp_path):
    (tmp_path / "assets").mkdir()
    for f in DEMO_MESH.parent.iterdir():
        shutil.copy(f, tmp_path / "assets" / f.name)
    (tmp_path / "s.yaml").write_text(
        "schema: 1\nname: rel\nobjects: [{id: 3, name: d, mesh: assets/demo_object.obj, units: m}]\n"
        "camera: {width: 64, height: 48, K: [[50, 0, 32], [0, 50, 24], [0, 0, 1]]}\n"
        "renders: {count: 1}\noutput: {dir: out}\n")
    spec = load_spec(tmp_path / "s.yaml")
    assert spec.resolve(spec.objects[0].mesh) == (tmp_path / "assets" / "demo_object.obj").resolve()
    assert spec.resolve(DEMO_MESH) == DEMO_MESH  # an absolute path as it is


def test_the_saved_spec_is_whole(write_spec):
    """The saved spec holds every field, defaults too, under the names a spec file uses."""
    spec = load_spec(write_spec(**{"composites.count": 2}))
    saved = spec.to_dict()
    assert saved["schema"] == 1 and "schema_version" not in saved and "source" not in saved
    assert saved["renders"]["renderer"] == "pyrender" and saved["renders"]["shading"] == "pbr"
    assert saved["composites"]["pool"] is None and saved["composites"]["viewpoints"] is None
    assert saved["scenes"] is None and saved["cycles"]["samples"] == 64
    assert parse_spec(saved) == spec.model_copy(update={"source": None})  # what is saved loads back the same


def test_composites_fall_back_to_the_renders_viewpoints_lighting_and_materials(write_spec):
    spec = load_spec(write_spec(**{"composites.count": 2}))
    assert spec.composites.viewpoints is None and spec.composite_viewpoints == spec.renders.viewpoints
    assert spec.composite_lighting == spec.renders.lighting
    assert spec.composite_materials == spec.renders.materials
    own = load_spec(write_spec("own.yaml", **{"composites.count": 2,
                                              "composites.viewpoints": {"distance_m": [0.5, 0.6]},
                                              "composites.lighting": {"ambient": [0.1, 0.2]},
                                              "composites.materials": {"color_jitter": 0.3}}))
    assert own.composite_viewpoints.distance_m == (0.5, 0.6) and own.composite_lighting.ambient == (0.1, 0.2)
    assert own.composite_materials.color_jitter == 0.3
    assert parse_spec(tiny_spec_dict(DEMO_MESH.parent)).composite_viewpoints.distance_m == (0.35, 0.6)  # no composites
