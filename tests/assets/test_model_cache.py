"""The model-info cache (pvnet_data.assets.model_cache): where it lives, that
what it gives back is what was computed, to the bit, and that a damaged or
foreign file is computed again and a cache that cannot be written is not used."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pvnet_data.assets.model_cache import cache_dir, cached_arrays
from pvnet_data.assets.models import load_model

from conftest import DEMO_MESH


@pytest.mark.parametrize("setting", ["off", "OFF", "0", "none", ""])
def test_off_turns_the_cache_off(monkeypatch, setting):
    monkeypatch.setenv("PVNET_DATA_CACHE", setting)
    assert cache_dir() is None


def test_the_folder_is_the_setting_else_the_users_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("PVNET_DATA_CACHE", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c"
    monkeypatch.delenv("PVNET_DATA_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "pvnet-data" / "models"


def test_cached_arrays_compute_once_per_key(monkeypatch, tmp_path):
    monkeypatch.setenv("PVNET_DATA_CACHE", str(tmp_path))
    calls = []

    def compute(value):
        def run():
            calls.append(value)
            return {"a": np.full(3, value, np.float64) / 3, "extra": np.zeros(1)}
        return run

    first = cached_arrays(("mesh", 1), ("a",), compute(1.0))
    again = cached_arrays(("mesh", 1), ("a",), compute(99.0))  # the key decides, not the function
    other = cached_arrays(("mesh", 2), ("a",), compute(2.0))
    assert calls == [1.0, 2.0]
    assert np.array_equal(again["a"], np.full(3, 1.0) / 3) and again["a"].dtype == np.float64
    assert np.array_equal(first["a"], again["a"]) and np.array_equal(other["a"], np.full(3, 2.0) / 3)
    assert set(again) == {"a"} and len(list(tmp_path.glob("*.npz"))) == 2  # only the names asked for are kept
    cached_arrays(("mesh", 1), ("a", "extra"), compute(3.0))  # a name the file lacks: computed again
    assert calls == [1.0, 2.0, 3.0]


def test_a_cache_that_cannot_be_written_is_not_used(monkeypatch, tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    monkeypatch.setenv("PVNET_DATA_CACHE", str(Path(blocked) / "sub"))
    out = cached_arrays(("k",), ("a",), lambda: {"a": np.arange(3)})
    assert np.array_equal(out["a"], np.arange(3)) and blocked.read_text() == "not a folder"


def test_model_info_cache_gives_the_same_model_bit_for_bit(tmp_path, monkeypatch):
    """The cached keypoints, hull and diameter are those computed afresh, to the
    bit; a damaged cache file is recomputed; other keypoint settings are
    another entry; ``off`` writes nothing."""
    monkeypatch.setenv("PVNET_DATA_CACHE", "off")
    fresh = load_model(DEMO_MESH, "m", keypoint_count=8)
    folder = tmp_path / "cache"
    monkeypatch.setenv("PVNET_DATA_CACHE", str(folder))

    def same(m):
        assert m.info.to_json() == fresh.info.to_json() and m.digest == fresh.digest
        assert np.array_equal(m.hull_vertices, fresh.hull_vertices) and m.hull_vertices.dtype == np.float64

    same(load_model(DEMO_MESH, "m", keypoint_count=8))  # computed, stored
    (entry,) = folder.glob("*.npz")
    same(load_model(DEMO_MESH, "m", keypoint_count=8))  # read back
    entry.write_bytes(entry.read_bytes()[:100])  # a crash mid-write, or a foreign file
    same(load_model(DEMO_MESH, "m", keypoint_count=8))
    assert len(entry.read_bytes()) > 100  # replaced
    other = load_model(DEMO_MESH, "m", keypoint_count=4)
    assert len(other.info.keypoints_3d) == 5 and len(list(folder.glob("*.npz"))) == 2
    scaled = load_model(DEMO_MESH, "mm", keypoint_count=8)  # the units change the mesh, so the key
    assert scaled.info.diameter == pytest.approx(fresh.info.diameter * 1e-3) and len(list(folder.glob("*.npz"))) == 3
