"""Where local workers come from (pvnet_data.generation.workers): on a
platform with a fork server, workers are forked from one that has imported
the preload list (a worker finds those modules loaded before it imports
anything) and more that the command adds; starting it leaves Ctrl-C's
handler as it was; elsewhere workers are spawned."""

from __future__ import annotations

import multiprocessing as mp
import signal
import sys

import pytest

from pvnet_data.generation import workers


def _loaded(names, queue):
    queue.put({n: n in sys.modules for n in names})


@pytest.fixture
def preload(monkeypatch):
    """The module's list of added preloads, restored after the test."""
    monkeypatch.setattr(workers, "_preload_more", [])
    return workers._preload_more


@pytest.mark.skipif("forkserver" not in mp.get_all_start_methods(), reason="no fork server on this platform")
def test_workers_are_forked_from_a_server_that_preloaded_the_list(preload):
    before = signal.getsignal(signal.SIGINT)
    workers.start_worker_server(("json", "json"))
    assert preload == ["json"]  # each module once
    assert signal.getsignal(signal.SIGINT) is before
    ctx = workers.worker_context()
    assert ctx.get_start_method() == "forkserver"
    queue = ctx.Queue()
    names = ["pvnet_data.generation.executors", "pvnet_data.generation.renders", "trimesh", "OpenGL"]
    p = ctx.Process(target=_loaded, args=(names, queue))
    p.start()
    found = queue.get(timeout=120)
    p.join(timeout=30)
    assert found == {"pvnet_data.generation.executors": True, "pvnet_data.generation.renders": True,
                     "trimesh": True, "OpenGL": False}  # OpenGL never: each worker loads it for its platform


def test_without_a_fork_server_workers_are_spawned(monkeypatch):
    monkeypatch.setattr(mp, "get_all_start_methods", lambda: ["spawn"])
    assert workers.worker_context().get_start_method() == "spawn"


def test_the_preload_list_names_importable_modules_and_no_opengl():
    import importlib.util

    assert all(importlib.util.find_spec(m) is not None for m in workers.WORKER_PRELOAD)
    assert not any(m.split(".")[0] in ("OpenGL", "pyrender", "torch") for m in workers.WORKER_PRELOAD)
