"""Spec files: the shipped recipes load; every kind of bad input names file, field and expectation."""

from __future__ import annotations

import subprocess
from pathlib import Path
import sys

import pydantic
import pytest
import yaml

from pvnet_data.errors import SpecError
from pvnet_data.spec import load_spec, spec_hash

from conftest import REPO


def test_demo_recipe_loads_frozen():
    spec = load_spec(REPO / "recipes" / "demo.yaml")
    assert spec.name == "demo" and spec.camera.width == 640
    assert spec.resolve(spec.objects[0].mesh).is_file()
    with pytest.raises(pydantic.ValidationError, match="Instance is frozen"):
        spec.seed = 3  # frozen


def test_linemod_recipe_parses_but_needs_the_users_files():
    with pytest.raises(SpecError, match=r"objects\[0\]\.mesh: .*does not exist"):
        load_spec(REPO / "recipes" / "linemod.yaml")


@pytest.mark.parametrize("override, field, words", [
    ("renders.bogus=1", "renders.bogus", "unknown key"),
    ("camera.width=abc", "camera.width", "integer"),
    ("camera.width=3", "camera.width", "greater than or equal to 8"),
    ("renders.viewpoints.distance_m=[2, 1]", "renders.viewpoints.distance_m", "lo <= hi"),
    ("renders.viewpoints.elevation_deg=[-100, 90]", "renders.viewpoints.elevation_deg", ">= -90"),
    ("renders.viewpoints.distance_m=[1]", "renders.viewpoints.distance_m", "expected two numbers [lo, hi]"),
    ("objects.0.units=inch", "objects[0].units", "'m', 'cm' or 'mm'"),
    ("objects.0.mesh=missing.ply", "objects[0].mesh", "does not exist"),
    ("camera.K=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]", "camera.K", "[0, 0, 1]"),
    ("output.image_format=bmp", "output.image_format", "'jpg' or 'png'"),
    ("schema=2", "schema", "schema version 1"),
    ("backgrounds.dir=/nonexistent/folder", "backgrounds.dir", "not a folder"),
    ("objects.0.id=0", "objects[0].id", "greater than or equal to 1"),
    ("camera.K=[[500, 1, 80], [0, 500, 60], [0, 0, 1]]", "camera.K", "expected no skew (K[0][1] = 0), got 1.0"),
    ("renders.count=-1", "renders.count", "greater than or equal to 0, got -1"),
])
def test_bad_fields_are_named(write_spec, override, field, words):
    path = write_spec()
    with pytest.raises(SpecError) as e:
        load_spec(path, ["renders.count=3", override])
    msg = str(e.value)  # an override's error names the --set item, then the field and file it sets
    assert msg.startswith(f"--set {override}: "), msg
    assert msg.endswith(f" (it sets {field} of {path})") and words in msg, msg
    key, _, raw = override.partition("=")
    written = write_spec("bad.yaml", **{key: yaml.safe_load(raw)})  # the same mistake in the file itself
    with pytest.raises(SpecError) as e:
        load_spec(written)
    assert str(e.value).startswith(f"{written}: {field}: ") and words in str(e.value), str(e.value)


def test_duplicate_object_ids(write_spec, tmp_path):
    from conftest import DEMO_MESH

    objs = [{"id": 1, "name": "a", "mesh": str(DEMO_MESH), "units": "m"},
            {"id": 1, "name": "b", "mesh": str(DEMO_MESH), "units": "m"}]
    path = write_spec(objects=objs)
    with pytest.raises(SpecError, match=r"objects: expected unique object ids"):
        load_spec(path)


def test_missing_required_and_bad_yaml(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("schema: 1\nname: x\n")
    with pytest.raises(SpecError, match=r"s.yaml: objects: missing required field"):
        load_spec(p)
    p.write_text("schema: 1\nname: [unclosed\n")
    with pytest.raises(SpecError, match=r"line \d+, column \d+: not valid YAML"):
        load_spec(p)
    with pytest.raises(SpecError, match="spec file not found"):
        load_spec(tmp_path / "none.yaml")


def test_override_errors(write_spec):
    """A malformed --set item is the command line's error, never the file's."""
    path = write_spec()
    for item in ("renders.count", "=3", " =3"):
        with pytest.raises(SpecError) as err:
            load_spec(path, [item])
        assert str(err.value) == f"--set {item}: expected KEY=VALUE, e.g. --set renders.count=100 (VALUE as YAML)"
        assert err.value.file is None
    with pytest.raises(SpecError, match=r"^--set renders.count=\[1: the value '\[1' is not valid YAML"):
        load_spec(path, ["renders.count=[1"])
    with pytest.raises(SpecError, match=r"^--set objects.5.units=mm: expected a list index below 1 at '5' "
                                        r"\(the list objects of .*tiny.yaml\)"):
        load_spec(path, ["objects.5.units=mm"])
    assert load_spec(path, ["renders.count=3", "seed=11"]).renders.count == 3


def test_relative_mesh_paths_resolve_against_the_spec_file(tmp_path):
    import shutil

    from conftest import DEMO_MESH

    (tmp_path / "assets").mkdir()
    for f in DEMO_MESH.parent.iterdir():
        shutil.copy(f, tmp_path / "assets" / f.name)
    (tmp_path / "s.yaml").write_text(
        "schema: 1\nname: rel\nobjects: [{id: 3, name: d, mesh: assets/demo_object.obj, units: m}]\n"
        "camera: {width: 64, height: 48, K: [[50, 0, 32], [0, 50, 24], [0, 0, 1]]}\n"
        "renders: {count: 1}\noutput: {dir: out}\n")
    spec = load_spec(tmp_path / "s.yaml")
    assert spec.resolve(spec.objects[0].mesh) == (tmp_path / "assets" / "demo_object.obj").resolve()


def test_hash_ignores_output_dir_but_not_content(write_spec):
    path = write_spec()
    a = load_spec(path)
    b = load_spec(path, ["output.dir=/elsewhere"])
    c = load_spec(path, ["seed=8"])
    assets = {"obj_1": "x"}
    assert spec_hash(a, assets) == spec_hash(b, assets)
    assert spec_hash(a, assets) != spec_hash(c, assets)
    assert spec_hash(a, assets) != spec_hash(a, {"obj_1": "y"})


def test_cli_reports_spec_errors_without_traceback(write_spec):
    path = write_spec()
    command = str(Path(sys.executable).parent / "pvnet-data")  # the installed command, as a user runs it
    r = subprocess.run([command, "render", str(path), "--set", "renders.count=-1"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith("pvnet-data render: error: --set renders.count=-1: ")  # the option, not the file
    assert "greater than or equal to 0" in r.stderr and f"(it sets renders.count of {path})" in r.stderr
    assert not (path.parent / "out").exists()


def test_the_saved_spec_is_whole(write_spec):
    """The saved spec holds every field, defaults too (that older data sets keep
    their hash is tests/test_spec_hashing.py's, against hashes stored at a release)."""
    spec = load_spec(write_spec(**{"composites.count": 2}))
    saved = spec.to_dict()
    assert saved["renders"]["renderer"] == "pyrender" and saved["renders"]["shading"] == "pbr"
    assert saved["composites"]["pool"] is None and saved["composites"]["viewpoints"] is None
    assert saved["scenes"] is None and saved["cycles"]["samples"] == 64
    phong = load_spec(write_spec("phong.yaml", **{"composites.count": 2, "renders.shading": "phong"}))
    assert spec_hash(phong, {"a": "1"}) != spec_hash(spec, {"a": "1"})
    other = load_spec(write_spec("later.yaml", **{"composites.count": 2, "renders.lighting.environment": 1.0}))
    assert spec_hash(other, {"a": "1"}) != spec_hash(spec, {"a": "1"})


def test_composites_fall_back_to_the_renders_viewpoints_and_lighting(write_spec):
    spec = load_spec(write_spec(**{"composites.count": 2}))
    assert spec.composites.viewpoints is None and spec.composite_viewpoints == spec.renders.viewpoints
    assert spec.composite_lighting == spec.renders.lighting
    own = load_spec(write_spec("own.yaml", **{"composites.count": 2, "composites.viewpoints": {"distance_m": [0.5, 0.6]},
                                              "composites.lighting": {"ambient": [0.1, 0.2]}}))
    assert own.composite_viewpoints.distance_m == (0.5, 0.6) and own.composite_lighting.ambient == (0.1, 0.2)


def test_cut_instances_cannot_be_occluded_by_depth(write_spec):
    with pytest.raises(SpecError, match="occlusion: depth needs rendered instances"):
        load_spec(write_spec(**{"composites": {"count": 2, "source": "elsewhere", "occlusion": "depth"}}))
