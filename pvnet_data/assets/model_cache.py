"""A cache of the costly model info, keyed by what it is computed from.

The FPS keypoints, the convex hull and the exact diameter of a mesh take most
of the time of loading a model (about 0.1 s for the demo object's 12,096
triangles), and every process that renders loads every model of a spec: the
command and each worker. They depend only on the mesh as loaded (its
geometry and appearance digest, which covers the units it was scaled by) and
the keypoint settings, so they are kept in one small ``.npz`` file per key
under ``$PVNET_DATA_CACHE`` (default ``$XDG_CACHE_HOME/pvnet-data/models``,
``~/.cache/...`` without it); ``PVNET_DATA_CACHE=off`` turns the cache off.

The arrays are stored exactly (float64), so a model loaded from the cache is
the same, bit for bit, as one computed afresh. An unreadable or foreign file
is ignored and replaced; a cache that cannot be written is simply not used.
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from pathlib import Path
from typing import Callable

import numpy as np

from pvnet_data.store.files import atomic_path, user_cache_dir

__all__ = ["CACHE_VERSION", "cache_dir", "cached_arrays"]

#: Bump when the computation of any cached value changes.
CACHE_VERSION = 1


def cache_dir() -> Path | None:
    """The cache folder, or None when the cache is off."""
    setting = os.environ.get("PVNET_DATA_CACHE")
    if setting is not None and setting.strip().lower() in ("", "off", "0", "none"):
        return None
    if setting:
        return Path(setting)
    return user_cache_dir("models")


def cached_arrays(key_parts: tuple, names: tuple[str, ...], compute: Callable[[], dict]) -> dict:
    """``compute()`` (a dict holding at least ``names``, numpy arrays), or the
    arrays stored for ``key_parts`` by an earlier call."""
    folder = cache_dir()
    if folder is None:
        return compute()
    key = hashlib.sha256(repr((CACHE_VERSION,) + tuple(key_parts)).encode()).hexdigest()
    path = folder / f"{key}.npz"
    try:
        with np.load(path, allow_pickle=False) as stored:
            if set(names) <= set(stored.files):
                return {name: stored[name] for name in names}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # absent, cut short, or foreign
        pass
    values = compute()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, **{name: np.asarray(values[name]) for name in names})
    except OSError:
        pass
    return values
