"""Where shards are made: in this process, in a pool of spawned processes, or
on Ray actors. Each executor runs :class:`ShardTask` s and reports, per shard, a
:class:`ShardResult`; the job (:mod:`pvnet_data.generation.jobs`) decides what
to make and records what was made.

A worker holds one *context* per part (its renderer, models, backgrounds),
made once by the part's ``make_context(payload, renderer_factory)`` and asked
for samples by index with ``make_sample(index)``.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import multiprocessing.util
import os
import queue
import signal
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple

from pvnet_data.errors import DatasetError, MissingDependencyError, PvnetDataError, WorkerError
from pvnet_data.generation.workers import worker_context
from pvnet_data.store.shards import shard_name, write_shard

log = logging.getLogger(__name__)

__all__ = ["ShardTask", "ShardResult", "make_shard", "LocalExecutor", "RayExecutor", "create_executor"]


@dataclass(frozen=True)
class ShardTask:
    """One shard to make: samples ``[first, stop)`` of ``part``, written to
    ``root/part/shard-{shard}.h5`` with ``attrs``."""

    part: str
    make_context: Callable  #: (payload, renderer_factory) -> object with make_sample(index) -> Sample | None
    shard: int
    first: int
    stop: int
    attrs: dict
    root: str
    image_format: str
    jpeg_quality: int

    @property
    def path(self) -> Path:
        return Path(self.root) / self.part / shard_name(self.shard)

    def __len__(self) -> int:
        return self.stop - self.first


class ShardResult(NamedTuple):
    part: str
    shard: int
    sha256: str
    count: int
    skipped: int


# --- worker side ---------------------------------------------------------------

_WORKER: dict = {}


class WorkerRenderer:
    """A worker's renderer factory: the first call makes the renderer, every
    later one (each part's context) gets the same, so that a worker holds one
    set of OpenGL contexts whatever parts it makes. Its attributes are the
    wrapped factory's (``backend``, ``shading``, ``gl``: what
    :func:`pvnet_data.generation.tiles.spec_renderer` checks)."""

    def __init__(self, factory):
        self.factory = factory
        self.renderer = None

    def __getattr__(self, name):
        if name in ("factory", "renderer"):  # not set yet: no recursion through __getattr__
            raise AttributeError(name)
        return getattr(self.factory, name)

    def __call__(self):
        if self.renderer is None:
            self.renderer = self.factory()
        return self.renderer

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None


class _ForwardLogs(logging.Handler):
    """A pool worker's log records, sent to the main process over the progress
    queue, so that the command's own logging shows them (its format, its
    ``WARNING:`` prefix; a forked worker has no handler of its own) and says a
    warning that several workers meet once."""

    def __init__(self, progress_queue):
        super().__init__(logging.INFO)
        self.queue = progress_queue

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.queue.put(("log", record.levelno, record.name, record.getMessage()))
        except Exception:  # a log line is not worth a crashed worker
            self.handleError(record)


def _init_worker(payload, renderer_factory, progress_queue, warm: tuple = ()):
    """Set up a worker: ``warm`` lists ``(part, make_context)`` to build at once,
    so that start-up overlaps the main process's own preparation."""
    _WORKER.clear()
    _WORKER.update(payload=payload, factory=WorkerRenderer(renderer_factory), queue=progress_queue, contexts={},
                   errors={})
    if mp.parent_process() is not None:  # a pool worker: free OpenGL before the interpreter shuts down
        mp.util.Finalize(None, _close_worker, exitpriority=10)
        if progress_queue is not None:  # Ctrl-C is the main process's to handle: it stops the workers
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            # Progress messages are not worth a hang: a worker leaving never waits for its queue thread
            # (which waits forever for the queue's lock when a killed worker died holding it).
            getattr(progress_queue, "cancel_join_thread", lambda: None)()
            root = logging.getLogger()
            root.handlers[:] = [_ForwardLogs(progress_queue)]
            root.setLevel(logging.INFO)
    for part, make_context in warm:
        try:
            _context(part, make_context)
        except Exception as exc:  # a pool respawns workers whose initializer raises: report it from a task
            if mp.parent_process() is None:
                raise
            _WORKER["errors"][part] = exc


def _context(part: str, make_context):
    if part in _WORKER["errors"]:
        raise _WORKER["errors"][part]
    ctx = _WORKER["contexts"].get(part)
    if ctx is None:
        ctx = _WORKER["contexts"][part] = make_context(_WORKER["payload"], _WORKER["factory"])
    return ctx


def _report(*message) -> None:
    q = _WORKER.get("queue")
    if q is not None:
        q.put(message)


def _as_user_error(exc: Exception, task: ShardTask, sample: str) -> PvnetDataError:
    """``exc`` as an error the user can read: our own errors as they are, others
    (a renderer crash, a bug) with the part and sample they happened at."""
    if isinstance(exc, PvnetDataError):
        return exc
    return WorkerError(str(Path(task.root) / task.part), sample, f"{type(exc).__name__}: {exc}",
                       traceback.format_exc())


def make_shard(task: ShardTask) -> ShardResult:
    """Make one shard's samples in this worker (each finished by its part,
    annotations and keypoint flags included) and write the shard."""
    _report("start", os.getpid(), task.part, task.shard)
    try:
        context = _context(task.part, task.make_context)
    except Exception as exc:
        raise _as_user_error(exc, task, "(worker set-up)") from None
    samples, skipped = [], 0
    for index in range(task.first, task.stop):
        try:
            sample = context.make_sample(index)
        except Exception as exc:
            raise _as_user_error(exc, task, f"{task.part}/{index:06d}") from None
        if sample is None:
            skipped += 1
        else:
            samples.append(sample)
        _report("tick", 1)
    attrs = {**task.attrs, "shard_index": task.shard, "first_index": task.first, "skipped": skipped}
    try:
        sha = write_shard(task.path, samples, attrs, task.image_format, task.jpeg_quality)
    except OSError as exc:
        raise DatasetError(task.path, f"cannot write this shard ({exc}); is the disk full? Free some room and run "
                                      "the same command again: the finished shards are kept") from None
    return ShardResult(task.part, task.shard, sha, len(samples), skipped)


def _close_worker():
    factory = _WORKER.get("factory")
    if factory is not None:
        factory.close()
    _WORKER.clear()


# --- executors -------------------------------------------------------------------

class _Tick:
    """The progress queue of a worker in this process: calls the current callback."""

    def __init__(self):
        self.callback = None

    def put(self, message: tuple) -> None:
        if message[0] == "tick" and self.callback is not None:
            self.callback(message[1])


def _ping() -> int:
    return os.getpid()


class LocalExecutor:
    """Runs shard tasks in this process (``workers == 1``) or in a pool of worker
    processes (:mod:`pvnet_data.generation.workers`: forked from a fork server,
    or spawned), reporting per-sample progress to a callback.

    A worker that dies (killed by the OOM killer, a crash in OpenGL) breaks the
    pool within moments; the shard it was making is made again in a fresh pool,
    up to ``retries`` times, after which the job stops with an error naming the
    shard and the signal. Shards the other workers had not finished are made
    again without counting against them. An error raised in a worker reaches
    the caller as it is (every error class of ours pickles)."""

    def __init__(self, payload, renderer_factory, workers: int, warm: tuple, retries: int = 2):
        self.workers, self.retries = workers, retries
        self.pool = None
        self._logged: set[tuple] = set()
        if workers == 1:
            self._tick = _Tick()
            _init_worker(payload, renderer_factory, self._tick)
            return
        self._ctx = worker_context()  # forked from a fork server, else spawned: never forked from here (OpenGL)
        self.queue = self._ctx.Queue()
        self._initargs = (payload, renderer_factory, self.queue, warm)
        self._new_pool()

    def _new_pool(self) -> None:
        self.pool = ProcessPoolExecutor(self.workers, mp_context=self._ctx, initializer=_init_worker,
                                        initargs=self._initargs)
        for _ in range(self.workers):  # start every worker now, so that they warm up while the job plans
            self.pool.submit(_ping)

    def _drain(self, tick, started: dict) -> None:
        while True:
            try:
                message = self.queue.get_nowait()
            except queue.Empty:
                return
            if message[0] == "tick":
                tick(message[1])
            elif message[0] == "start":
                started[message[1]] = (message[2], message[3])
            elif message[0] == "log":
                _, level, name, text = message
                if (level, name, text) not in self._logged:  # the same warning from every worker: said once
                    self._logged.add((level, name, text))
                    logging.getLogger(name).log(level, "%s", text)

    def run(self, tasks: list[ShardTask], tick: Callable[[int], None],
            record: Callable[[ShardResult], None]) -> None:
        if self.pool is None:
            self._tick.callback = tick
            for task in tasks:
                record(make_shard(task))
            return
        todo, tries = list(tasks), {}
        while todo:
            processes = dict(getattr(self.pool, "_processes", None) or {})
            futures = {self.pool.submit(make_shard, task): task for task in todo}
            todo, started, pending = [], {}, set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                self._drain(tick, started)
                processes.update(getattr(self.pool, "_processes", None) or {})
                for future in done:
                    try:
                        record(future.result())
                    except BrokenProcessPool:
                        todo.append(futures[future])
            self._drain(tick, started)
            if todo:
                self._recover(todo, tries, started, processes)

    def _recover(self, todo: list[ShardTask], tries: dict, started: dict, processes: dict) -> None:
        """After a worker died: count the lost shards' tries, clean up after the
        dead workers and start a fresh pool (or stop, past ``retries``)."""
        # Let the broken pool finish its own clean-up first: it joins its workers, so that each exit
        # status is read once, by it (a fork server's worker reports its status through a pipe that
        # two readers at once would race for, leaving one of them "255").
        self.pool.shutdown(wait=True, cancel_futures=True)
        codes = {}
        for pid, proc in processes.items():
            proc.join(timeout=5)
            codes[pid] = proc.exitcode
        dead = {pid for pid, code in codes.items() if code not in (0, None, -signal.SIGTERM)}
        lost = {started[pid] for pid in dead if pid in started}
        by_key = {(t.part, t.shard): t for t in todo}
        folders = {Path(task.root) / task.part for task in by_key.values()}
        for pid in codes:  # the dead worker, and those the broken pool terminated, leave temporary files behind
            for folder in folders:
                for tmp in folder.glob(f"*.tmp-{pid}"):
                    tmp.unlink(missing_ok=True)
        for key in lost or set(by_key):
            tries[key] = tries.get(key, 0) + 1
            if tries[key] > self.retries:
                task = by_key.get(key)
                sig = [-codes[p] for p in dead if started.get(p) == key] or ["?"]
                name = signal.Signals(sig[0]).name if isinstance(sig[0], int) and sig[0] > 0 else str(sig[0])
                raise DatasetError(Path(task.root) / task.part if task else key[0],
                                   f"shard {key[1]}: its worker died {tries[key]} times (last by {name}); the other "
                                   "shards are kept: run the same command again to resume")
        # A worker killed while its queue thread held the progress queue's lock leaves the lock held for
        # good (seen as a pool that hung on shutdown): the fresh pool gets a fresh queue.
        self.queue = self._ctx.Queue()
        self._initargs = (self._initargs[0], self._initargs[1], self.queue, self._initargs[3])
        log.warning("a worker died (%s) making shard(s) %s; making them again in a fresh pool",
                    ", ".join(f"pid {p}: exit {codes[p]}" for p in sorted(dead)) or "?",
                    ", ".join(f"{part}/{k}" for part, k in sorted(lost)) or "?")
        self._new_pool()

    def close(self, failed: bool) -> None:
        if self.pool is None:
            _close_worker()
            return
        processes = list((getattr(self.pool, "_processes", None) or {}).values())
        if failed:  # stop now: an error or Ctrl-C, nothing more to wait for
            for proc in processes:
                proc.terminate()
        self.pool.shutdown(wait=not failed, cancel_futures=True)
        for proc in processes:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()


class RayExecutor:
    """Runs shard tasks on Ray actors (one renderer each), on an existing
    cluster (``address``) or a local one. Shards are the unit: a worker lost
    mid-shard leaves at most a temporary file (removed when its shard is made
    again or on the next run), a fresh actor replaces it, and the shard is made
    again, up to ``retries`` times."""

    def __init__(self, payload, renderer_factory, workers: int, warm: tuple, address: str | None,
                 retries: int = 3):
        try:
            import ray
        except ImportError:
            raise MissingDependencyError("--executor ray needs Ray: pip install 'pvnet-data[ray]'") from None
        self.ray, self.retries = ray, retries
        self._owns = not ray.is_initialized()
        if self._owns:
            kwargs = {"address": address} if address else {"num_cpus": workers}
            ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False, **kwargs)
        if not address:
            workers = max(1, int(workers))
        else:
            workers = max(1, int(workers) or int(ray.cluster_resources().get("CPU", 1)))

        @ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)
        class ShardWorker:
            def __init__(self, payload, renderer_factory, warm):
                _init_worker(payload, renderer_factory, None, warm)

            def make(self, task):
                return make_shard(task)

        self._actor_class, self._actor_args = ShardWorker, (payload, renderer_factory, warm)
        self.actors = [self._new_actor() for _ in range(workers)]
        self.workers = workers

    def _new_actor(self):
        return self._actor_class.remote(*self._actor_args)

    def run(self, tasks: list[ShardTask], tick: Callable[[int], None],
            record: Callable[[ShardResult], None]) -> None:
        ray = self.ray
        todo = list(tasks)
        tries = {id(t): 0 for t in tasks}
        running = {}
        idle = list(self.actors)
        while todo or running:
            while todo and idle:
                task, actor = todo.pop(0), idle.pop(0)
                running[actor.make.remote(task)] = (task, actor)
            done, _ = ray.wait(list(running), num_returns=1)
            task, actor = running.pop(done[0])
            try:
                result = ray.get(done[0])
                idle.append(actor)
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError):
                # A lost worker: a fresh actor takes its place (calls to it wait for its start).
                fresh = self._new_actor()
                self.actors[self.actors.index(actor)] = fresh
                idle.append(fresh)
                tries[id(task)] += 1
                if tries[id(task)] > self.retries:
                    raise DatasetError(Path(task.root) / task.part, f"shard {task.shard} failed {tries[id(task)]} "
                                                                    "times on Ray workers; see the Ray logs") from None
                log.warning("a Ray worker died making shard %s of %s; making it again", task.shard, task.part)
                todo.insert(0, task)
                continue
            except ray.exceptions.RayTaskError as exc:
                raise exc.as_instanceof_cause() from None
            tick(len(task))
            record(result)

    def close(self, failed: bool) -> None:
        for actor in self.actors:
            self.ray.kill(actor)
        if self._owns:
            self.ray.shutdown()


def create_executor(kind: str, payload, renderer_factory, workers: int, warm: tuple,
                    ray_address: str | None = None):
    """The executor named ``kind``: 'local' (a process pool) or 'ray'."""
    if kind == "ray":
        return RayExecutor(payload, renderer_factory, workers, warm, ray_address)
    if kind == "local":
        return LocalExecutor(payload, renderer_factory, max(1, int(workers)), warm)
    raise ValueError(f"unknown executor {kind!r}")
