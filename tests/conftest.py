"""Shared fixtures: tiny specs over the shipped demo object, and the data sets
rendered from them, built once per session; markers that skip what a bare
install cannot run."""

from __future__ import annotations

import copy
import importlib.util
import json
import os
import signal
import tempfile
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
# The model-info cache (pvnet_data.assets.model_cache) of this test run: fresh, never the user's.
os.environ["PVNET_DATA_CACHE"] = tempfile.mkdtemp(prefix="pvnet-data-test-cache-")
# A suite started in the background of a shell without job control (`cmd &`, nohup, some CI runners)
# inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler; the Ctrl-C tests
# (in this process and in the commands they start, which would inherit it) need SIGINT delivered.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
DEMO_MESH = REPO / "recipes" / "assets" / "demo_object.obj"
DEMO_OBJECT = {"id": 1, "name": "duck", "mesh": str(DEMO_MESH), "units": "m"}
LINEMOD_K = [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]]


def tiny_spec_dict(out_dir: Path, **changes) -> dict:
    """A small, fast spec: 160x120 images, a few renders, shards of 4.

    ``changes`` are dotted keys (``**{"renders.count": 3}``); a whole section is
    replaced by its top-level key (``camera={...}``); a number in the path
    indexes a list (``**{"objects.0.symmetries": {...}}``)."""
    spec = {
        "schema": 1, "name": "tiny", "seed": 7,
        "objects": [dict(DEMO_OBJECT)],
        "keypoints": {"count": 8},
        "camera": {"width": 160, "height": 120, "K": [[143.1, 0, 80.3], [0, 143.4, 60.6], [0, 0, 1]]},
        "backgrounds": {"dir": None},
        "renders": {"count": 10, "viewpoints": {"distance_m": [0.35, 0.6], "center_jitter_px": 10}},
        "output": {"dir": str(out_dir), "shard_size": 4, "image_format": "png"},
    }
    for key, value in changes.items():
        node = spec
        parts = key.split(".")
        for p in parts[:-1]:
            node = node[int(p)] if isinstance(node, list) else node.setdefault(p, {})
        if isinstance(node, list):
            node[int(parts[-1])] = copy.deepcopy(value)
        else:
            node[parts[-1]] = copy.deepcopy(value)
    return spec


def composite_changes(**composites) -> dict:
    """Spec changes for a composites-only tiny data set on a 200x150 camera."""
    return {"camera": {"width": 200, "height": 150, "K": [[180.0, 0, 100.2], [0, 181.0, 74.6], [0, 0, 1]]},
            "renders.count": 0,
            "composites": {"count": 12, "instances": [2, 4], "scale": [0.9, 1.1], "min_visib_fract": 0.0,
                           "viewpoints": {"distance_m": [0.3, 0.5]}, **composites}}


@pytest.fixture
def write_spec(tmp_path):
    """write_spec(**changes) -> path of a tiny spec file (changes as dotted keys)."""

    def _write(name: str = "tiny.yaml", **changes) -> Path:
        path = tmp_path / name
        path.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **changes), sort_keys=False))
        return path

    return _write


@pytest.fixture(scope="session")
def make_dataset(tmp_path_factory):
    """make_dataset(name, **spec_changes) -> the folder of a data set rendered
    from ``tiny_spec_dict(..., **spec_changes)`` with one OSMesa worker, through
    the ``pvnet-data render`` command.

    Data sets are cached by their spec changes: identical ones are rendered
    once per session (``name`` only names the folder), so a test must not
    modify what it gets; write outputs elsewhere. The spec file the data set
    was made from is ``root.parent / "spec.yaml"``.
    """
    from pvnet_data_app import cli

    cache: dict[str, Path] = {}

    def _make(name: str, **changes) -> Path:
        key = json.dumps(changes, sort_keys=True, default=str)
        if key not in cache:
            folder = tmp_path_factory.mktemp(name)
            spec = folder / "spec.yaml"
            spec.write_text(yaml.safe_dump(tiny_spec_dict(folder / "data", **changes), sort_keys=False))
            rc = cli.main(["render", str(spec), "--workers", "1", "--gl", "osmesa", "--quiet"])
            assert rc == 0, f"pvnet-data render {spec} failed with exit status {rc}"
            cache[key] = folder / "data"
        return cache[key]

    return _make


# Markers: what a test needs beyond the base install, skipped cleanly without it.
NEEDS = {
    "gl": (("pyrender", "OpenGL"), "needs the OpenGL renderer: the render extra and pyrender (see README)"),
    "torch": (("torch",), "needs torch (the train extra)"),
    "ray": (("ray",), "needs ray (the ray extra)"),
    "physics": (("pybullet",), "needs pybullet (the scenes extra)"),
}


def _missing(modules) -> list[str]:
    """Modules that are not installed, found without importing them (importing
    OpenGL here would fix its platform for the whole test process)."""
    return [m for m in modules if importlib.util.find_spec(m) is None]


def _blender_missing() -> str | None:
    """Why the Cycles backend cannot run here (no Blender environment), or None."""
    from pvnet_data.errors import PvnetDataError
    from pvnet_data.renderers.cycles_env import ENV_VAR, INSTALL_COMMAND, blender_python

    try:
        found = blender_python(required=False)
    except PvnetDataError as exc:
        return str(exc)
    return None if found else f"no Blender environment (run `{INSTALL_COMMAND}` or set ${ENV_VAR})"


def pytest_collection_modifyitems(config, items):
    skips = {}
    for marker, (modules, reason) in NEEDS.items():
        missing = _missing(modules)
        if missing:
            skips[marker] = pytest.mark.skip(reason=f"{reason}; missing {', '.join(missing)}")
    if any(item.get_closest_marker("cycles") is not None for item in items):
        why = _blender_missing() if "gl" not in skips else "needs the render extra (pyrender) too"
        if why:
            skips["cycles"] = pytest.mark.skip(reason=f"needs Blender for the Cycles backend: {why}")
    for item in items:
        if "make_dataset" in getattr(item, "fixturenames", ()) and item.get_closest_marker("gl") is None:
            item.add_marker(pytest.mark.gl)  # every data set is rendered
        for marker, skip in skips.items():
            if item.get_closest_marker(marker) is not None:
                item.add_marker(skip)
