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


def _render_without_writing(tmp_path, python: str) -> subprocess.CompletedProcess:
    spec = tmp_path / "mine.yaml"
    spec.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **{"renders.renderer": "cycles"})))
    env = {**os.environ, ENV_VAR: python}
    return subprocess.run([PVNET_DATA, "render", str(spec)], capture_output=True, text=True, env=env, timeout=300)


def test_a_blender_python_without_bpy_stops_before_writing(tmp_path):
    """$PVNET_DATA_BLENDER_PYTHON at a Python that cannot import bpy (this one: it has numpy 2 and no bpy):
    one line naming the variable and the install command, before anything is written."""
    run = _render_without_writing(tmp_path, sys.executable)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    assert lines[0].startswith(f"pvnet-data render: error: ${ENV_VAR}={sys.executable}: this Python cannot import "
                               "bpy (ModuleNotFoundError: No module named 'bpy'); point $PVNET_DATA_BLENDER_PYTHON "
                               "at the Python of an environment with bpy==5.0.1"), lines
    assert "pvnet-data install-cycles" in lines[0]
    assert not (tmp_path / "out").exists()


def test_a_blender_python_that_is_no_program_names_the_variable(tmp_path):
    not_a_program = tmp_path / "notes.yaml"
    not_a_program.write_text("x: 1\n")
    run = _render_without_writing(tmp_path, str(not_a_program))
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines() == [
        f"pvnet-data render: error: ${ENV_VAR}={not_a_program}: not an executable file, so not a Python; point "
        f"${ENV_VAR} at the Python of an environment with bpy==5.0.1 (`pvnet-data install-cycles --dir DIR` makes "
        "one: DIR/bin/python), or unset it to use `pvnet-data install-cycles`'s"], run.stderr
    assert not (tmp_path / "out").exists()


def test_cycles_device_is_read_in_any_case():
    from pvnet_data.spec.cycles import CyclesSpec

    assert CyclesSpec(device="cuda").device == "CUDA" and CyclesSpec(device="optix").device == "OPTIX"
    with pytest.raises(ValueError, match="'CPU', 'CUDA' or 'OPTIX'"):
        CyclesSpec(device="metal")


def _install(tmp_path, *args) -> subprocess.CompletedProcess:
    return subprocess.run([PVNET_DATA, "install-cycles", "--dir", str(tmp_path / "env"), *args], capture_output=True,
                          text=True, timeout=600, cwd=tmp_path)


def test_install_cycles_with_a_missing_wheel_leaves_nothing(tmp_path):
    run = _install(tmp_path, "--wheel", "nope.whl")
    assert run.returncode == 2
    assert run.stderr.strip() == ("pvnet-data install-cycles: error: install-cycles: --wheel nope.whl: no such file (a "
                                  "downloaded bpy==5.0.1 wheel for Python 3.11, bpy-5.0.1-cp311-...whl; or leave "
                                  "--wheel out to get it from PyPI)"), run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_install_cycles_that_pip_refuses_leaves_nothing(tmp_path):
    """A wheel pip cannot install: pip's reason in one line of ours, and the staged environment removed."""
    (tmp_path / "nope.whl").write_bytes(b"not a wheel")
    run = _install(tmp_path, "--wheel", "nope.whl")
    assert run.returncode == 2, run.stderr
    error = [l for l in run.stderr.splitlines() if "error:" in l]
    assert error == [f"pvnet-data install-cycles: error: install-cycles: installing {tmp_path / 'nope.whl'} and "
                     "numpy<2 failed: nope.whl is not a valid wheel filename.; nothing was installed"], run.stderr
    assert "failed (exit" not in run.stderr and "Traceback" not in run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nope.whl"]  # no env, no staging folder


def test_install_cycles_refuses_a_folder_that_is_not_its_own(tmp_path):
    (tmp_path / "env").mkdir()
    (tmp_path / "env" / "mine.txt").write_text("keep me")
    run = _install(tmp_path)
    assert run.returncode == 2
    assert "exists and is not a finished Blender environment of pvnet-data" in run.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["env"] and (tmp_path / "env" / "mine.txt").is_file()
