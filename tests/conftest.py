"""Shared fixtures: tiny specs over the shipped demo object, written per test."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
DEMO_MESH = REPO / "recipes" / "assets" / "demo_object.obj"
LINEMOD_K = [[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]]


def tiny_spec_dict(out_dir: Path, **changes) -> dict:
    """A small, fast spec: 160x120 images, a few renders, shards of 4."""
    spec = {
        "schema": 1, "name": "tiny", "seed": 7,
        "objects": [{"id": 1, "name": "duck", "mesh": str(DEMO_MESH), "units": "m"}],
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
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return spec


@pytest.fixture
def write_spec(tmp_path):
    """write_spec(**changes) -> path of a tiny spec file (changes as dotted keys)."""

    def _write(name: str = "tiny.yaml", **changes) -> Path:
        path = tmp_path / name
        path.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **changes), sort_keys=False))
        return path

    return _write
