"""The public API (pvnet_data/__init__.py): every name of ``__all__`` is the
object of the module the table names, loaded on first use, so that ``import
pvnet_data`` itself loads none of the library's modules; an unknown name is an
AttributeError."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

import pvnet_data


@pytest.mark.parametrize("name", sorted(pvnet_data._PUBLIC))
def test_each_public_name_is_its_modules_object(name):
    module = importlib.import_module(pvnet_data._PUBLIC[name])
    assert getattr(pvnet_data, name) is getattr(module, name)


def test_all_and_dir_are_the_public_names_and_the_version():
    assert set(pvnet_data.__all__) == {"__version__", *pvnet_data._PUBLIC}
    assert dir(pvnet_data) == sorted(pvnet_data.__all__)
    assert pvnet_data.__version__.count(".") == 2


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="module 'pvnet_data' has no attribute 'render'"):
        pvnet_data.render  # noqa: B018
    assert not hasattr(pvnet_data, "_nothing")


def test_import_loads_no_module_of_the_library_until_a_name_is_used():
    code = ("import sys, pvnet_data\n"
            "before = sorted(m for m in sys.modules if m.startswith('pvnet_data.'))\n"
            "pvnet_data.SpecError\n"
            "after = sorted(m for m in sys.modules if m.startswith('pvnet_data.'))\n"
            "print(before, 'pvnet_data.errors' in after)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[] True"
