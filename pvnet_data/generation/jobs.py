"""Running a generation job: shards planned by the job, made by workers,
verified, recorded in the manifest, resumable.

The job (not a directory scan) assigns shard numbers: shard k of a part holds
samples ``[k * shard_size, (k + 1) * shard_size)``. Every sample is seeded by
its index, so the shards are the same whatever ``workers`` is. Only the main
process writes the manifest, atomically, after every finished shard; a rerun
of the same command verifies what is there, keeps it and makes the rest.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import multiprocessing.util
import platform
import queue
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from pvnet_data import __version__
from pvnet_data.assets.backgrounds import Backgrounds
from pvnet_data.store.dataset import MANIFEST, MANIFEST_FORMAT, MANIFEST_FORMAT_VERSION, read_manifest, write_manifest
from pvnet_data.errors import DatasetError
from pvnet_data.assets.models import ObjectModel, load_model, write_ply
from pvnet_data.store.shards import file_sha256, shard_name, write_shard
from pvnet_data.spec import DatasetSpec, spec_hash

log = logging.getLogger(__name__)


def load_spec_models(spec: DatasetSpec) -> list[ObjectModel]:
    return [load_model(spec.resolve(o.mesh), o.units, o.id, o.name, spec.keypoints.count,
                       spec.keypoints.surface_samples, o.symmetric) for o in spec.objects]


def spec_backgrounds(spec: DatasetSpec) -> Backgrounds:
    folder = spec.resolve(spec.backgrounds.dir) if spec.backgrounds.dir is not None else None
    return Backgrounds(folder)


@dataclass
class PartPlan:
    """The shards of one part: ``name`` (folder), ``kind``, planned sample count
    (samples may be skipped when ``exact_counts`` is False), shard size."""

    name: str
    kind: str
    total: int
    shard_size: int
    make_context: Callable  # (payload, renderer_factory) -> object with make_sample(index) -> dict | None
    meta: dict = field(default_factory=dict)
    exact_counts: bool = True

    @property
    def num_shards(self) -> int:
        return -(-self.total // self.shard_size)

    def shard_range(self, k: int) -> range:
        return range(k * self.shard_size, min(self.total, (k + 1) * self.shard_size))


@dataclass
class Job:
    """Everything the main process needs to make and record a data set."""

    root: Path
    digest: str  #: decides resumption: the same digest means the same samples
    manifest: dict  #: the manifest's fixed fields (name, spec or source, ...)
    objects: list  #: (ObjectModel, extra manifest fields) per object
    plans: list
    image_format: str = "jpg"
    jpeg_quality: int = 95


# --- worker side ---------------------------------------------------------------

_WORKER: dict = {}


def _init_worker(payload, renderer_factory, progress_queue, warm: tuple = ()):
    """Set up a worker: ``warm`` lists ``(part, make_context)`` to build at once,
    so that start-up overlaps the main process's own preparation."""
    _WORKER.clear()
    _WORKER.update(payload=payload, factory=renderer_factory, queue=progress_queue, contexts={}, errors={})
    if mp.parent_process() is not None:  # a pool worker: free OpenGL before the interpreter shuts down
        mp.util.Finalize(None, _close_worker, exitpriority=10)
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


def _make_shard(args) -> tuple:
    part, make_context, k, first, stop, attrs, root, image_format, jpeg_quality, keypoints_3d = args
    q = _WORKER["queue"]
    context = _context(part, make_context)
    samples, skipped = [], 0
    for index in range(first, stop):
        sample = context.make_sample(index)
        if sample is None:
            skipped += 1
        else:
            samples.append(sample)
        if q is not None:
            q.put(1)
    path = Path(root) / part / shard_name(k)
    sha = write_shard(path, samples, {**attrs, "shard_index": k, "first_index": first, "skipped": skipped},
                      image_format, jpeg_quality, keypoints_3d)
    return part, k, sha, len(samples), skipped


def _close_worker():
    for context in _WORKER.get("contexts", {}).values():
        renderer = getattr(context, "renderer", None)
        if renderer is not None:
            renderer.close()
    _WORKER.clear()


class _Executor:
    """Runs shard jobs in this process (``workers == 1``) or in a pool of spawned
    processes, reporting per-sample progress to a callback."""

    def __init__(self, payload, renderer_factory, workers: int, warm: tuple):
        self.workers = workers
        self._tick = None
        if workers == 1:
            class _Tick:
                def put(inner, n):
                    if self._tick is not None:
                        self._tick(n)

            _init_worker(payload, renderer_factory, _Tick())
            self.pool = None
        else:
            ctx = mp.get_context("spawn")  # a fresh interpreter per worker: OpenGL must not cross a fork
            self.queue = ctx.Queue()
            self.pool = ctx.Pool(workers, initializer=_init_worker,
                                 initargs=(payload, renderer_factory, self.queue, warm))

    def run(self, jobs, tick, record) -> None:
        if self.pool is None:
            self._tick = tick
            for job in jobs:
                record(*_make_shard(job)[1:])
            return
        pending = {self.pool.apply_async(_make_shard, (job,)) for job in jobs}
        while pending:
            try:
                tick(self.queue.get(timeout=0.2))
                continue
            except queue.Empty:
                pass
            for res in [r for r in pending if r.ready()]:
                pending.discard(res)
                record(*res.get()[1:])  # re-raises a worker's exception here
        while True:
            try:
                tick(self.queue.get_nowait())
            except queue.Empty:
                break

    def close(self, failed: bool) -> None:
        if self.pool is None:
            _close_worker()
            return
        if failed:
            self.pool.terminate()
        else:
            self.pool.close()
        self.pool.join()


# --- main side -------------------------------------------------------------------

def _environment(gl: str | None) -> dict:
    import h5py
    import cv2

    return {"python": sys.version.split()[0], "platform": platform.platform(), "numpy": np.__version__,
            "h5py": h5py.__version__, "opencv": cv2.__version__, "gl": gl}


def _check_existing(root: Path, digest: str, overwrite: bool) -> dict | None:
    """The manifest of a resumable run in ``root``, or None to start afresh."""
    if not root.exists():
        return None
    if (root / MANIFEST).is_file():
        manifest = read_manifest(root)
        if manifest.get("spec_hash") == digest:
            return manifest
        if not overwrite:
            raise DatasetError(root, f"holds a data set made from another spec (hash {manifest.get('spec_hash')}, "
                                     f"this spec {digest}); choose another output.dir (--set output.dir=...) "
                                     "or pass --overwrite to replace it")
        for part in manifest.get("parts", {}):
            shutil.rmtree(root / part, ignore_errors=True)
        shutil.rmtree(root / "models", ignore_errors=True)
        (root / MANIFEST).unlink()
        return None
    if any(root.iterdir()):
        raise DatasetError(root, f"exists, is not empty and has no {MANIFEST}: not a pvnet-data output "
                                 "folder; refusing to write into it")
    return None


def _verified_shards(root: Path, plan: PartPlan, entry: dict | None, digest: str) -> dict[int, dict]:
    """Shards of ``plan`` already on disk and whole: listed with a matching checksum,
    or complete files the manifest did not get to record (checked by their attrs)."""
    import h5py

    folder = root / plan.name
    folder.mkdir(parents=True, exist_ok=True)
    for tmp in folder.glob("*.tmp-*"):
        tmp.unlink()
    listed = {int(s["shard_index"]): s for s in (entry or {}).get("shards", [])}
    done = {}
    for k in range(plan.num_shards):
        path = folder / shard_name(k)
        if not path.exists():
            continue
        expected = len(plan.shard_range(k))
        rec = listed.get(k)
        if rec is not None and (rec["count"] == expected or not plan.exact_counts) \
                and file_sha256(path) == rec["sha256"]:
            done[k] = rec
            continue
        try:
            with h5py.File(path, "r") as f:
                count = int(f.attrs.get("count", -1))
                ok = (f.attrs.get("spec_hash") == digest and int(f.attrs.get("shard_index", -1)) == k
                      and f.attrs.get("part") == plan.name
                      and (count == expected or (not plan.exact_counts and "skipped" in f.attrs)))
                skipped = int(f.attrs.get("skipped", 0))
        except OSError:
            ok = False
        if ok and rec is None:
            done[k] = _shard_record(plan, k, file_sha256(path), count, skipped)
        else:
            log.warning("%s: damaged or foreign shard, making it again", path)
            path.unlink()
    for path in folder.glob("shard-*.h5"):  # shards beyond this plan (e.g. count lowered)
        k = int(path.stem.split("-")[1])
        if k >= plan.num_shards:
            path.unlink()
    return done


def _shard_record(plan: PartPlan, k: int, sha: str, count: int, skipped: int = 0) -> dict:
    rec = {"file": f"{plan.name}/{shard_name(k)}", "shard_index": k, "first_index": k * plan.shard_size,
           "count": count, "sha256": sha}
    if not plan.exact_counts:
        rec["skipped"] = skipped
    return rec


class _RayExecutor:
    """Runs shard jobs as tasks on Ray actors (one renderer each), on an existing
    cluster (``address``) or a local one. Shards are the unit: a worker lost
    mid-shard leaves at most a temporary file (removed when its shard is made
    again or on the next run), a fresh actor replaces it, and the shard is made
    again, up to ``retries`` times."""

    def __init__(self, payload, renderer_factory, workers: int, warm: tuple, address: str | None,
                 retries: int = 3):
        try:
            import ray
        except ImportError:
            from pvnet_data.errors import MissingDependencyError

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

            def make(self, job):
                return _make_shard(job)

        self._new_actor = lambda: ShardWorker.remote(payload, renderer_factory, warm)
        self.actors = [self._new_actor() for _ in range(workers)]
        self.workers = workers

    def run(self, jobs, tick, record) -> None:
        ray = self.ray
        queue_ = list(jobs)
        tries = {id(j): 0 for j in jobs}
        running = {}
        idle = list(self.actors)
        while queue_ or running:
            while queue_ and idle:
                job, actor = queue_.pop(0), idle.pop(0)
                running[actor.make.remote(job)] = (job, actor)
            done, _ = ray.wait(list(running), num_returns=1)
            ref = done[0]
            job, actor = running.pop(ref)
            try:
                part, k, sha, count, skipped = ray.get(ref)
                idle.append(actor)
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError):
                # A lost worker: a fresh actor takes its place (calls to it wait for its start).
                fresh = self._new_actor()
                self.actors[self.actors.index(actor)] = fresh
                idle.append(fresh)
                tries[id(job)] += 1
                if tries[id(job)] > self.retries:
                    raise DatasetError(Path(job[6]) / job[0], f"shard {job[2]} failed {tries[id(job)]} times "
                                                             "on Ray workers; see the Ray logs") from None
                log.warning("a Ray worker died making shard %s of %s; making it again", job[2], job[0])
                queue_.insert(0, job)
                continue
            except ray.exceptions.RayTaskError as exc:
                raise exc.as_instanceof_cause() from None
            tick(len(range(job[3], job[4])))
            record(k, sha, count, skipped)

    def close(self, failed: bool) -> None:
        for actor in self.actors:
            self.ray.kill(actor)
        if self._owns:
            self.ray.shutdown()


def run_job(payload, warm: tuple, build: Callable[[], Job], renderer_factory, workers: int = 1,
            progress: bool = True, overwrite: bool = False, gl: str | None = None,
            executor: str = "local", ray_address: str | None = None) -> Path:
    """Make every missing shard of the job that ``build`` describes and record
    them in its manifest; returns the data set folder.

    Workers start first, with ``payload`` (what their ``make_context`` gets) and
    the ``warm`` ``(part, make_context)`` pairs, so that their start-up overlaps
    ``build`` (model loading, checks) in this process."""
    if executor == "ray":
        executor = _RayExecutor(payload, renderer_factory, workers, warm, ray_address)
    elif executor == "local":
        executor = _Executor(payload, renderer_factory, max(1, int(workers)), warm)
    else:
        raise ValueError(f"unknown executor {executor!r}")
    failed = True
    try:
        root = _run(build(), executor, progress, overwrite, gl)
        failed = False
    finally:
        executor.close(failed)
    return root


def _run(job: Job, executor: "_Executor", progress: bool, overwrite: bool, gl) -> Path:
    from tqdm import tqdm

    root = job.root
    manifest = _check_existing(root, job.digest, overwrite)
    root.mkdir(parents=True, exist_ok=True)
    if manifest is None:
        manifest = {"format": MANIFEST_FORMAT, "format_version": MANIFEST_FORMAT_VERSION, **job.manifest,
                    "spec_hash": job.digest, "pvnet_data_version": __version__, "objects": [], "parts": {}}
    manifest["environment"] = _environment(gl)
    (root / "models").mkdir(exist_ok=True)
    manifest["objects"] = []
    for model, extra in job.objects:
        model_file = f"models/obj_{model.info.obj_id:06d}.ply"
        write_ply(root / model_file, model.vertices, model.faces)
        manifest["objects"].append({**model.info.to_json(), "model_file": model_file, "units": "m", **extra})
    write_manifest(root, manifest)

    for plan in job.plans:
        entry = manifest["parts"].get(plan.name)
        done = _verified_shards(root, plan, entry, job.digest)
        entry = manifest["parts"][plan.name] = {"kind": plan.kind, "planned": plan.total,
                                                "shard_size": plan.shard_size, **plan.meta, "complete": False}

        def update(final: bool = False):
            entry["shards"] = sorted(done.values(), key=lambda s: s["shard_index"])
            entry["count"] = sum(s["count"] for s in entry["shards"])
            if not plan.exact_counts:
                entry["skipped"] = sum(s.get("skipped", 0) for s in entry["shards"])
            entry["complete"] = final and len(done) == plan.num_shards
            write_manifest(root, manifest)

        update()
        todo = [k for k in range(plan.num_shards) if k not in done]
        num_kp = {len(m.info.keypoints_3d) for m, _ in job.objects}
        attrs = {"part": plan.name, "spec_hash": job.digest, "num_keypoints": max(num_kp) if num_kp else 0}
        kp3 = {m.info.obj_id: m.info.keypoints_3d for m, _ in job.objects}
        jobs = [(plan.name, plan.make_context, k, plan.shard_range(k).start, plan.shard_range(k).stop, attrs,
                 str(root), job.image_format, job.jpeg_quality, kp3) for k in todo]
        already = sum(len(plan.shard_range(k)) for k in done)
        bar = tqdm(total=plan.total, initial=already, unit="img", desc=f"{root.name}/{plan.name}",
                   disable=not progress, smoothing=0.05, dynamic_ncols=True)

        def record(k, sha, count, skipped):
            done[k] = _shard_record(plan, k, sha, count, skipped)
            bar.set_postfix_str(f"shards {len(done)}/{plan.num_shards}")
            update()

        try:
            executor.run(jobs, bar.update, record)
        except KeyboardInterrupt:
            bar.close()
            raise DatasetError(root, f"interrupted; {len(done)} of {plan.num_shards} shards of {plan.name} "
                                     "are complete and kept; rerun the same command to make the rest") from None
        bar.close()
        update(final=True)
    return root


def render_context(spec, renderer_factory):
    """Worker-side context for the ``renders`` part."""
    from pvnet_data.generation.renders import RenderContext

    models = load_spec_models(spec)
    renderer = renderer_factory()
    for m in models:
        renderer.add_object(m.info.obj_id, m.mesh)
    return RenderContext(spec, models, renderer, spec_backgrounds(spec))


def composite_context(spec, renderer_factory):
    """Worker-side context for the ``composites`` part."""
    from pvnet_data.generation.composites import CompositeContext

    return CompositeContext.create(spec, renderer_factory)


def spec_plans(spec: DatasetSpec) -> list[PartPlan]:
    """The parts that ``pvnet-data render`` makes for a spec."""
    plans = []
    total = spec.renders.count * len(spec.objects)
    if total > 0:
        plans.append(PartPlan("renders", "render", total, spec.output.shard_size, render_context,
                              {"per_object": spec.renders.count}))
    if spec.composites is not None and spec.composites.count > 0:
        plans.append(PartPlan("composites", "composite", spec.composites.count * len(spec.objects),
                              spec.output.shard_size, composite_context,
                              {"per_object": spec.composites.count, "source": spec.composites.source}))
    return plans


def symmetries_json(obj) -> dict:
    """An object's symmetries as BOP's models_info.json writes them, but in metres."""
    if obj.symmetries is None:
        return {}
    from pvnet_data.assets.models import UNIT_SCALE

    scale = UNIT_SCALE[obj.units]
    discrete = []
    for m in obj.symmetries.discrete:
        T = np.asarray(m, np.float64).reshape(4, 4).copy()
        T[:3, 3] *= scale
        discrete.append(T.ravel().tolist())
    continuous = [{"axis": list(c.axis), "offset": [v * scale for v in c.offset]} for c in obj.symmetries.continuous]
    return {"symmetries_discrete": discrete, "symmetries_continuous": continuous}


def spec_job(spec: DatasetSpec) -> Job:
    """The job of ``pvnet-data render``: models and assets loaded, digest computed."""
    models = load_spec_models(spec)
    assets = {f"obj_{m.info.obj_id}": m.digest for m in models}
    assets["backgrounds"] = spec_backgrounds(spec).digest()
    if spec.composites is not None:
        from pvnet_data.generation.composites import distractor_digests, source_digest

        assets.update(distractor_digests(spec))
        if spec.composites.source != "render":
            assets["composites_source"] = source_digest(spec)
    objects = [(m, {"mesh": str(o.mesh), "num_keypoints": spec.keypoints.count, **symmetries_json(o)})
               for m, o in zip(models, spec.objects)]
    return Job(root=Path(spec.output.dir), digest=spec_hash(spec, assets),
               manifest={"name": spec.name, "spec_file": str(spec.source) if spec.source else None,
                         "spec": spec.to_dict(), "assets": assets},
               objects=objects, plans=spec_plans(spec), image_format=spec.output.image_format,
               jpeg_quality=spec.output.jpeg_quality)


def render_dataset(spec: DatasetSpec, renderer_factory, workers: int = 1, progress: bool = True,
                   overwrite: bool = False, gl: str | None = None, executor: str = "local",
                   ray_address: str | None = None) -> Path:
    """``pvnet-data render``: every part the spec asks for, into ``spec.output.dir``;
    ``executor`` 'local' (a process pool) or 'ray' (actors on a Ray cluster)."""
    start = time.perf_counter()
    plans = spec_plans(spec)
    workers = max(1, min(int(workers), sum(p.num_shards for p in plans)))
    warm = tuple((p.name, p.make_context) for p in plans[:1])
    root = run_job(spec, warm, lambda: spec_job(spec), renderer_factory, workers, progress, overwrite, gl,
                   executor, ray_address)
    log.info("done in %.1f s", time.perf_counter() - start)
    return root
