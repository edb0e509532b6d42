"""The wheel users get: every module of the library, the repository's
renderers/ and cli.py mapped into the package namespace (pvnet_data.renderers,
pvnet_data_app.cli), and no generic top-level name such as ``cli`` or
``renderers`` in site-packages."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import REPO

# What is not source: left out of the copy the wheel is built from, so that a
# stale build/ (setuptools copies build/lib into every wheel) cannot hide or add files.
NOT_SOURCE = (".git", ".venv", "build", "dist", "out", "runs", "*.egg-info", "__pycache__", ".pytest_cache",
              ".ruff_cache")


def _setuptools_is_new_enough() -> bool:
    try:
        import setuptools
    except ImportError:
        return False
    return int(setuptools.__version__.split(".")[0]) >= 77  # pyproject.toml's build-system.requires


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(*NOT_SOURCE))
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "dist"), str(src)]
    if _setuptools_is_new_enough():
        cmd.insert(5, "--no-build-isolation")  # about 2 s; with isolation pip first installs setuptools
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    (path,) = (tmp / "dist").glob("pvnet_data-*.whl")
    with zipfile.ZipFile(path) as z:
        yield z


def _sources(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*.py") if "__pycache__" not in p.parts}


def test_wheel_holds_every_module_under_the_package_namespace(wheel):
    names = set(wheel.namelist())
    expected = ({f"pvnet_data/{f}" for f in _sources(REPO / "pvnet_data")}
                | {f"pvnet_data/renderers/{f}" for f in _sources(REPO / "renderers")}
                | {f"pvnet_data/renderers/shaders/{p.name}" for p in (REPO / "renderers" / "shaders").glob("*.frag")}
                | {"pvnet_data_app/cli.py"})
    assert expected - names == set(), "modules missing from the wheel (pyproject.toml's [tool.setuptools] packages)"
    # Nothing else: pvnet_data_app's folder is the repository root, so any other
    # *.py there would be installed as pvnet_data_app.<name>.
    extra = {n for n in names if not n.startswith("pvnet_data-0") and not n.endswith(".dist-info/")} - expected
    assert extra == set(), "files in the wheel that are not the package's modules and shaders"


def test_wheel_has_no_generic_top_level_names(wheel):
    tops = {n.split("/")[0] for n in wheel.namelist()}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"pvnet_data", "pvnet_data_app"}
    assert "cli.py" not in tops and "renderers" not in tops


def test_console_script_points_at_the_mapped_cli(wheel):
    (ep,) = [n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt")]
    cfg = configparser.ConfigParser()
    cfg.read_string(wheel.read(ep).decode())
    assert dict(cfg["console_scripts"]) == {"pvnet-data": "pvnet_data_app.cli:main"}
