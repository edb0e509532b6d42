"""Where local worker processes come from: a fork server.

A spawned worker starts a fresh interpreter and imports numpy, OpenCV, h5py,
trimesh, SciPy and the part modules itself: about a second of CPU each, on the
same cores as the main process's own imports. Where the platform has one
(Linux, macOS), workers are instead forked from a *fork server*: a fresh
interpreter started once per command, which imports :data:`WORKER_PRELOAD`
and nothing else (no OpenGL, no context, no threads), so that each worker
starts from it in milliseconds. ``pvnet-data`` starts the server first thing
(:func:`start_worker_server`), so that its imports overlap the command's own.

OpenGL is not preloaded: each worker loads it for its own platform. A forked
worker has the environment the server was started with; what a worker needs
set (the OpenGL platform, Mesa's threads and shader cache) it sets itself.
Elsewhere (Windows) workers are spawned.

This module imports nothing heavy, so that the command can call it before
anything else.
"""

from __future__ import annotations

import multiprocessing as mp

__all__ = ["WORKER_PRELOAD", "worker_context", "start_worker_server"]

#: What the fork server imports once for all the workers forked from it (with
#: the modules the composition root adds, such as its renderer backends: the
#: library names none).
WORKER_PRELOAD = ("pvnet_data.generation.executors", "pvnet_data.generation.renders",
                  "pvnet_data.generation.composites", "pvnet_data.generation.scenes", "pvnet_data.generation.truncation",
                  "pvnet_data.formats.real", "trimesh")
_preload_more: list[str] = []


def worker_context():
    """The multiprocessing context local workers are started with: the fork
    server's (see the module docstring) where there is one, else spawn."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([*WORKER_PRELOAD, *_preload_more])
    return ctx


def start_worker_server(preload: tuple[str, ...] = ()) -> None:
    """Start the fork server now (it imports in the background; returns at
    once), so that workers asked for later start without waiting for it;
    ``preload``: more modules for it to import (``pvnet_data.renderers``, the
    command's backends)."""
    _preload_more.extend(m for m in preload if m not in _preload_more)
    if worker_context().get_start_method() == "forkserver":
        import multiprocessing.forkserver
        import signal
        import threading

        # The server is started ignoring Ctrl-C (an ignored signal stays ignored in the program it
        # runs): a Ctrl-C while it imports would otherwise kill it with a traceback of its own, and
        # Ctrl-C is the command's to handle (its workers ignore it too, and are stopped by it).
        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            multiprocessing.forkserver.ensure_running()
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)
