"""Without Blender, renders.renderer: cycles fails at once, saying how to
install it, and leaves nothing behind (no marker: this runs everywhere)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pvnet_data.errors import MissingDependencyError, PvnetDataError
from pvnet_data.renderers.cycles_env import ENV_VAR, blender_python

from conftest import tiny_spec_dict

PVNET_DATA = str(Path(sys.executable).with_name("pvnet-data"))


def test_no_blender_environment_names_the_install_command(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert blender_python(required=False) is None
    with pytest.raises(MissingDependencyError, match=r"pvnet-data install-cycles.*PVNET_DATA_BLENDER_PYTHON"):
        blender_python()


def test_a_wrong_blender_python_names_the_variable(tmp_path, monkeypatch):
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "nowhere" / "python"))
    with pytest.raises(PvnetDataError, match=rf"\${ENV_VAR}=.*nowhere/python: expected the Python"):
        blender_python()


def test_render_with_cycles_but_no_blender_stops_before_writing(tmp_path):
    spec = tmp_path / "tiny.yaml"
    spec.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **{"renders.renderer": "cycles"})))
    env = {k: v for k, v in os.environ.items() if k != ENV_VAR}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")
    run = subprocess.run([PVNET_DATA, "render", str(spec)], capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 2, run.stderr
    assert "pvnet-data render: error: renders.renderer: cycles needs Blender" in run.stderr
    assert "pvnet-data install-cycles" in run.stderr and "Traceback" not in run.stderr
    assert not (tmp_path / "out").exists()
