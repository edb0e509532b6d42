"""Loading a spec file (pvnet_data.spec.loading): the shipped recipes load,
frozen; what is not a spec (no file, bad YAML, missing fields, a wrong schema,
files named that are not there) is refused naming the file and the field; the
command line says it in one line, without a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pydantic
import pytest

from pvnet_data.errors import SpecError
from pvnet_data.spec import CompositeSpec, ViewpointSpec, field_range, load_spec, parse_spec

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
    ("objects.0.mesh=missing.ply", "objects[0].mesh", "does not exist"),
    ("backgrounds.dir=/nonexistent/folder", "backgrounds.dir", "not a folder"),
    ("schema=2", "schema", "schema version 1"),
])
def test_files_that_are_not_there_and_other_schemas_are_named(named_both_ways, override, field, words):
    named_both_ways(override, field, words)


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


def test_parse_spec_refuses_what_is_not_a_mapping_or_has_no_schema():
    with pytest.raises(SpecError) as e:
        parse_spec([1, 2])
    assert "expected a mapping of spec fields at the top level, got list" in str(e.value)
    with pytest.raises(SpecError) as e:
        parse_spec({"name": "x"})
    assert e.value.field == "schema" and "expected 'schema: 1' as the first line" in str(e.value)


def test_field_range_is_the_fields_own_bounds():
    """The bounds a command-line option shares with its spec field, read from
    the field (CompositeSpec.max_redraws: 0..1000; a field without bounds: None)."""
    assert field_range(CompositeSpec, "max_redraws") == (0, 1000)
    assert field_range(CompositeSpec, "min_visib_fract") == (0.0, 1.0)
    assert field_range(ViewpointSpec, "center_jitter_px") == (0.0, None)
    assert field_range(CompositeSpec, "source") == (None, None)


def test_cli_reports_spec_errors_without_traceback(write_spec):
    path = write_spec()
    command = str(Path(sys.executable).parent / "pvnet-data")  # the installed command, as a user runs it
    r = subprocess.run([command, "render", str(path), "--set", "renders.count=-1"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith("pvnet-data render: error: --set renders.count=-1: ")  # the option, not the file
    assert "greater than or equal to 0" in r.stderr and f"(it sets renders.count of {path})" in r.stderr
    assert not (path.parent / "out").exists()
