"""``--set a.b=value`` (pvnet_data.spec.overrides): values read as YAML set
the field they name, list items by index; a malformed item is the command
line's error, never the file's; an error in a field is blamed on the item that
set it."""

from __future__ import annotations

import pytest

from pvnet_data.errors import SpecError
from pvnet_data.spec import load_spec
from pvnet_data.spec.overrides import apply_overrides, override_of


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


def test_values_are_yaml_set_where_the_key_says():
    data = {"renders": {"count": 1}, "objects": [{"id": 1, "units": "m"}, {"id": 2, "units": "m"}]}
    out = apply_overrides(data, ["renders.count=7", "objects.1.units=mm",
                                 "camera.K=[[1, 0, 0], [0, 1, 0], [0, 0, 1]]",
                                 "name=x: y"])
    assert out == {"renders": {"count": 7}, "objects": [{"id": 1, "units": "m"}, {"id": 2, "units": "mm"}],
                   "camera": {"K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "name": {"x": "y"}}  # YAML
    assert out is data  # the spec's data as loaded, edited in place


def test_a_field_inside_a_value_that_is_not_a_mapping_is_refused():
    with pytest.raises(SpecError, match=r"^--set renders.count.x=1: cannot set a field inside a int"):
        apply_overrides({"renders": {"count": 1}}, ["renders.count.x=1"])


@pytest.mark.parametrize("field, expected", [
    ("renders.count", "renders.count=2"),  # the last item that sets it
    ("renders.viewpoints.distance_m", "renders.viewpoints={distance_m: [1, 2]}"),  # an item that sets around it
    ("objects[0].units", "objects.0.units=mm"),  # the error's [0] is the override's .0
    ("camera.width", None),
    ("render", None),  # a prefix of a name is not a field around it
])
def test_the_item_blamed_is_the_last_that_sets_the_field(field, expected):
    items = ["renders.count=1", "renders.viewpoints={distance_m: [1, 2]}", "objects.0.units=mm", "renders.count=2"]
    assert override_of(field, items) == expected
