"""Where Blender's Python lives, whether it works, and how it gets there.

bpy 5.0.1 (the newest for Python 3.11) requires numpy < 2 and pvnet-data
numpy >= 2; pip cannot hold both in one environment, so the Cycles backend
runs Blender in a virtual environment of its own (``docs/cycles.md``).
:func:`blender_python` finds it: ``$PVNET_DATA_BLENDER_PYTHON`` when set,
else the one ``pvnet-data install-cycles`` makes under the user cache
(``~/.cache/pvnet-data/blender-5.0.1``). :func:`check_blender` runs it once
(it imports bpy, is 5.0.1, and finds the ``cycles.device`` asked for), before
a job writes anything. :func:`install` makes it, staged: a failed install
leaves nothing.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from pvnet_data.errors import MissingDependencyError, PvnetDataError, SpecError
from pvnet_data.store.files import user_cache_dir

#: The bpy release the backend is built and tested on, and the numpy it needs.
BPY_REQUIREMENT = "bpy==5.0.1"
BPY_VERSION = (5, 0, 1)
NUMPY_REQUIREMENT = "numpy<2"
ENV_VAR = "PVNET_DATA_BLENDER_PYTHON"
INSTALL_COMMAND = "pvnet-data install-cycles"
READY = "pvnet-data-ready"  # written last into a finished environment

__all__ = ["BPY_REQUIREMENT", "ENV_VAR", "INSTALL_COMMAND", "blender_python", "check_blender", "default_env_dir",
           "install"]


def default_env_dir() -> Path:
    return user_cache_dir("blender-5.0.1")


def _python_of(env: Path) -> Path:
    return env / "bin" / "python"


def _fix_variable(given: str) -> str:
    return (f"point ${ENV_VAR} at the Python of an environment with {BPY_REQUIREMENT} (`{INSTALL_COMMAND} --dir DIR` "
            f"makes one: DIR/bin/python), or unset it to use `{INSTALL_COMMAND}`'s")


def blender_python(required: bool = True) -> Path | None:
    """The Python interpreter that has bpy: ``$PVNET_DATA_BLENDER_PYTHON``,
    else the default environment's; None (or, with ``required``, an error
    that gives the install command) when there is none."""
    given = os.environ.get(ENV_VAR)
    if given:
        path = Path(given)
        if not path.is_file():
            raise PvnetDataError(f"${ENV_VAR}={given}: expected the Python of an environment with "
                                 f"{BPY_REQUIREMENT}, no such file; {_fix_variable(given)}")
        if not os.access(path, os.X_OK):
            raise PvnetDataError(f"${ENV_VAR}={given}: not an executable file, so not a Python; "
                                 f"{_fix_variable(given)}")
        return path
    path = _python_of(default_env_dir())
    if path.is_file() and (default_env_dir() / READY).is_file():
        return path
    if not required:
        return None
    raise MissingDependencyError(
        f"renders.renderer: cycles needs Blender's Python module ({BPY_REQUIREMENT}, which needs numpy<2) in an "
        f"environment of its own: run `{INSTALL_COMMAND}` (about 1 GB, a minute) or set ${ENV_VAR} to the "
        "Python of an environment that has it")


# What the probe runs in Blender's Python: one JSON line after the marker (bpy prints lines of its own).
_PROBE = r"""
import json, sys
out = {}
try:
    import bpy
except BaseException as exc:
    out["error"] = f"{type(exc).__name__}: {exc}"
else:
    out["version"] = list(bpy.app.version)
    device = sys.argv[1]
    if device != "CPU" and tuple(bpy.app.version) == tuple(json.loads(sys.argv[2])):
        prefs = bpy.context.preferences.addons["cycles"].preferences
        try:
            prefs.compute_device_type = device
            prefs.get_devices()
            out["devices"] = sorted({d.type for d in prefs.devices})
        except (TypeError, ValueError, RuntimeError) as exc:
            out["devices"] = []
            out["device_error"] = str(exc).strip().splitlines()[-1]
print("\nPVNET-DATA-PROBE " + json.dumps(out), flush=True)
"""

_checked: dict[tuple[str, str], dict] = {}


def _where(python: Path) -> str:
    given = os.environ.get(ENV_VAR)
    return f"${ENV_VAR}={given}" if given else f"Blender's environment ({python.parent.parent})"


def _fix(python: Path) -> str:
    if os.environ.get(ENV_VAR):
        return _fix_variable(os.environ[ENV_VAR])
    return f"remove {python.parent.parent} and run `{INSTALL_COMMAND}` again"


def check_blender(device: str = "CPU", source=None) -> dict:
    """Run Blender's Python once (per interpreter and device, per process):
    it must import bpy 5.0.1 and, for ``device`` CUDA or OPTIX, find such a
    device. Returns what it found (``version``, ``devices``); raises one line
    naming ``$PVNET_DATA_BLENDER_PYTHON`` or the environment, or the spec's
    ``cycles.device`` (``source``: the spec file), and the fix."""
    python = blender_python()
    key = (str(python), device)
    if key in _checked:
        return _checked[key]
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    try:
        run = subprocess.run([str(python), "-c", _PROBE, device, json.dumps(BPY_VERSION)], capture_output=True,
                             text=True, env=env, timeout=300)
    except (OSError, subprocess.TimeoutExpired) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        raise PvnetDataError(f"{_where(python)}: cannot run it ({reason}); {_fix(python)}") from None
    lines = [l for l in run.stdout.splitlines() if l.startswith("PVNET-DATA-PROBE ")]
    if not lines:
        said = [l for l in (run.stderr + run.stdout).strip().splitlines() if l.strip()]
        raise PvnetDataError(f"{_where(python)}: it exited {run.returncode} without answering"
                             f"{' (' + said[-1].strip() + ')' if said else ''}; {_fix(python)}")
    found = json.loads(lines[-1][len("PVNET-DATA-PROBE "):])
    if "error" in found:
        raise PvnetDataError(f"{_where(python)}: this Python cannot import bpy ({found['error']}); {_fix(python)}")
    version = tuple(found["version"])
    if version != BPY_VERSION:
        raise PvnetDataError(f"{_where(python)}: it has bpy {'.'.join(map(str, version))}, the Cycles backend needs "
                             f"{BPY_REQUIREMENT} (another Blender gives other bytes); {_fix(python)}")
    if device != "CPU" and device not in found.get("devices", []):
        sees = ", ".join(found.get("devices") or []) or "none"
        why = f" ({found['device_error']})" if found.get("device_error") else ""
        raise SpecError(source, "cycles.device", f"{device}: Blender finds no {device} device here (it sees: {sees})"
                                                 f"{why}; use cycles.device: CPU, or run on a machine with an "
                                                 f"NVIDIA GPU and its driver")
    _checked[key] = found
    return found


def _last_error(output: str) -> str:
    """pip's own reason, in one line: its last ``ERROR:`` line, else its last line."""
    lines = [l.strip() for l in output.splitlines() if l.strip()]
    errors = [l for l in lines if l.startswith("ERROR:")]
    line = (errors or lines or ["(it printed nothing)"])[-1]
    return line[len("ERROR:"):].strip() if line.startswith("ERROR:") else line


def _relocate(stage: Path, env: Path) -> None:
    """The staged environment's scripts name its folder (their #! lines, activate): make them name ``env``."""
    for f in (stage / "bin").iterdir():
        if f.is_symlink() or not f.is_file():
            continue
        try:
            text = f.read_text()
        except (UnicodeDecodeError, OSError):
            continue
        if str(stage) in text:
            f.write_text(text.replace(str(stage), str(env)))
    cfg = stage / "pyvenv.cfg"
    cfg.write_text(cfg.read_text().replace(str(stage), str(env)))


def install(env: Path | None = None, wheel: str | None = None, quiet: bool = False,
            base_python: str | None = None) -> Path:
    """Make the Blender environment at ``env`` (default :func:`default_env_dir`):
    a virtual environment of ``base_python`` (default: this one; bpy 5.0.1 is
    built for Python 3.11) with ``numpy<2`` and bpy (``wheel``: a downloaded bpy
    wheel file instead of PyPI's), checked by importing bpy. It is made in a
    staging folder beside ``env`` and renamed to ``env`` only when it works; a
    failure (or an interrupt) removes the staging folder, so nothing is left.
    Returns its Python. Safe to run again: a finished one is kept."""
    env = Path(env or default_env_dir()).absolute()
    python = _python_of(env)
    if python.is_file() and (env / READY).is_file():
        return python
    if env.exists() and (not env.is_dir() or any(env.iterdir())):
        raise PvnetDataError(f"install-cycles: {env} exists and is not a finished Blender environment of pvnet-data "
                             "(a half-made one from an earlier version, or something else): remove it, or name "
                             "another folder with --dir")
    if wheel is not None and not Path(wheel).is_file():
        raise PvnetDataError(f"install-cycles: --wheel {wheel}: no such file (a downloaded {BPY_REQUIREMENT} wheel "
                             "for Python 3.11, bpy-5.0.1-cp311-...whl; or leave --wheel out to get it from PyPI)")
    wheel = str(Path(wheel).absolute()) if wheel is not None else None
    try:
        env.parent.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=f".{env.name}.partial-", dir=env.parent))
        umask = os.umask(0)
        os.umask(umask)
        stage.chmod(0o777 & ~umask)  # mkdtemp's 0700 is no environment's
    except OSError as exc:
        raise PvnetDataError(f"install-cycles: cannot write in {env.parent} ({exc.strerror})") from None
    staged = _python_of(stage)

    def step(what: str, cmd: list[str]) -> str:
        try:
            run = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as exc:
            raise PvnetDataError(f"install-cycles: {what}: cannot run {cmd[0]} ({exc.strerror}); nothing was "
                                 "installed") from None
        if run.returncode != 0:
            raise PvnetDataError(f"install-cycles: {what} failed: {_last_error(run.stderr + run.stdout)}; nothing "
                                 "was installed")
        return run.stdout

    try:
        if not quiet:
            print(f"install-cycles: making Blender's environment ({BPY_REQUIREMENT}, {NUMPY_REQUIREMENT}; about 1 GB) "
                  f"in {env}", file=sys.stderr)
        step(f"making a virtual environment with {base_python or sys.executable}",
             [base_python or sys.executable, "-m", "venv", "--prompt", env.name, str(stage)])
        step(f"installing {wheel or BPY_REQUIREMENT} and {NUMPY_REQUIREMENT}",
             [str(staged), "-m", "pip", "install", "-q", "--disable-pip-version-check", NUMPY_REQUIREMENT,
              wheel or BPY_REQUIREMENT])
        out = step("importing bpy", [str(staged), "-c", "import bpy, numpy; print(bpy.app.version_string, "
                                                        "numpy.__version__)"])
        version = out.split()[0] if out.split() else "?"
        if version != ".".join(map(str, BPY_VERSION)):
            raise PvnetDataError(f"install-cycles: {wheel or BPY_REQUIREMENT} gave bpy {version}, the Cycles backend "
                                 f"needs {BPY_REQUIREMENT}; nothing was installed")
        _relocate(stage, env)
        (stage / READY).write_text(out)
        if env.is_dir():
            env.rmdir()  # an empty folder, checked above
        os.rename(stage, env)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    print(f"Blender {version} ready in {env}", file=sys.stderr)
    return python
