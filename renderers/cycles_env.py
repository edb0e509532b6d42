"""Where Blender's Python lives, and how it gets there.

bpy 5.0.1 (the newest for Python 3.11) requires numpy < 2 and pvnet-data
numpy >= 2; pip cannot hold both in one environment, so the Cycles backend
runs Blender in a virtual environment of its own (``docs/cycles.md``).
:func:`blender_python` finds it: ``$PVNET_DATA_BLENDER_PYTHON`` when set,
else the one ``pvnet-data install-cycles`` makes under the user cache
(``~/.cache/pvnet-data/blender-5.0.1``). :func:`install` makes it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from pvnet_data.errors import MissingDependencyError, PvnetDataError
from pvnet_data.store.files import user_cache_dir

#: The bpy release the backend is built and tested on, and the numpy it needs.
BPY_REQUIREMENT = "bpy==5.0.1"
NUMPY_REQUIREMENT = "numpy<2"
ENV_VAR = "PVNET_DATA_BLENDER_PYTHON"
INSTALL_COMMAND = "pvnet-data install-cycles"

__all__ = ["BPY_REQUIREMENT", "ENV_VAR", "INSTALL_COMMAND", "blender_python", "default_env_dir", "install"]


def default_env_dir() -> Path:
    return user_cache_dir("blender-5.0.1")


def _python_of(env: Path) -> Path:
    return env / "bin" / "python"


def blender_python(required: bool = True) -> Path | None:
    """The Python interpreter that has bpy: ``$PVNET_DATA_BLENDER_PYTHON``,
    else the default environment's; None (or, with ``required``, an error
    that gives the install command) when there is none."""
    given = os.environ.get(ENV_VAR)
    if given:
        path = Path(given)
        if not path.is_file():
            raise PvnetDataError(f"${ENV_VAR}={given}: expected the Python of an environment with "
                                 f"{BPY_REQUIREMENT}, no such file")
        return path
    path = _python_of(default_env_dir())
    if path.is_file() and (default_env_dir() / "pvnet-data-ready").is_file():
        return path
    if not required:
        return None
    raise MissingDependencyError(
        f"renders.renderer: cycles needs Blender's Python module ({BPY_REQUIREMENT}, which needs numpy<2) in an "
        f"environment of its own: run `{INSTALL_COMMAND}` (about 1 GB, a minute) or set ${ENV_VAR} to the "
        "Python of an environment that has it")


def install(env: Path | None = None, wheel: str | None = None, quiet: bool = False,
            base_python: str | None = None) -> Path:
    """Make the Blender environment at ``env`` (default :func:`default_env_dir`):
    a virtual environment of ``base_python`` (default: this one; bpy 5.0.1 is
    built for Python 3.11) with ``numpy<2`` and bpy (``wheel``: a downloaded bpy
    wheel file instead of PyPI's), checked by importing bpy. Returns its
    Python. Safe to run again: a finished one is kept."""
    env = Path(env or default_env_dir())
    python = _python_of(env)
    ready = env / "pvnet-data-ready"
    if python.is_file() and ready.is_file():
        return python
    if not python.is_file():
        env.parent.mkdir(parents=True, exist_ok=True)
        try:
            subprocess.run([base_python or sys.executable, "-m", "venv", str(env)], check=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            raise PvnetDataError(f"install-cycles: cannot make a virtual environment in {env} ({exc})") from None
    pip = [str(python), "-m", "pip", "install", "--disable-pip-version-check"] + (["-q"] if quiet else [])
    try:
        subprocess.run(pip + [NUMPY_REQUIREMENT, wheel or BPY_REQUIREMENT], check=True)
        out = subprocess.run([str(python), "-c", "import bpy, numpy; print(bpy.app.version_string, numpy.__version__)"],
                             check=True, capture_output=True, text=True)
    except subprocess.CalledProcessError as exc:
        raise PvnetDataError(f"install-cycles: `{' '.join(exc.cmd)}` failed (exit {exc.returncode}); "
                             f"{(exc.stderr or '').strip()[-500:]}") from None
    ready.write_text(out.stdout)
    print(f"Blender {out.stdout.split()[0]} ready in {env}", file=sys.stderr)
    return python
