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

from . import __version__
from .backgrounds import Backgrounds
from .dataset import MANIFEST, MANIFEST_FORMAT, MANIFEST_FORMAT_VERSION, read_manifest, write_manifest
from .errors import DatasetError
from .models import ObjectModel, load_model, write_ply
from .shards import file_sha256, shard_name, write_shard
from .spec import DatasetSpec, spec_hash

log = logging.getLogger(__name__)


def load_spec_models(spec: DatasetSpec) -> list[ObjectModel]:
    return [load_model(spec.resolve(o.mesh), o.units, o.id, o.name, spec.keypoints.count,
                       spec.keypoints.surface_samples, o.symmetric) for o in spec.objects]


def spec_backgrounds(spec: DatasetSpec) -> Backgrounds:
    folder = spec.resolve(spec.backgrounds.dir) if spec.backgrounds.dir is not None else None
    return Backgrounds(folder)


@dataclass
class PartPlan:
    """The shards of one part: ``name`` (folder), ``kind``, sample count, shard size."""

    name: str
    kind: str
    total: int
    shard_size: int
    make_context: Callable  # (spec, renderer_factory) -> object with make_sample(index)
    meta: dict = field(default_factory=dict)

    @property
    def num_shards(self) -> int:
        return -(-self.total // self.shard_size)

    def shard_range(self, k: int) -> range:
        return range(k * self.shard_size, min(self.total, (k + 1) * self.shard_size))


# --- worker side ---------------------------------------------------------------

_WORKER: dict = {}


def _init_worker(spec, renderer_factory, progress_queue, warm: tuple = ()):
    """Set up a worker: ``warm`` lists ``(part, make_context)`` to build at once,
    so that start-up overlaps the main process's own preparation."""
    _WORKER.clear()
    _WORKER.update(spec=spec, factory=renderer_factory, queue=progress_queue, contexts={}, errors={})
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
        ctx = _WORKER["contexts"][part] = make_context(_WORKER["spec"], _WORKER["factory"])
    return ctx


def _make_shard(args) -> tuple[str, int, str, int]:
    part, make_context, k, first, stop, attrs, root = args
    spec, q = _WORKER["spec"], _WORKER["queue"]
    context = _context(part, make_context)
    samples = []
    for index in range(first, stop):
        samples.append(context.make_sample(index))
        if q is not None:
            q.put(1)
    path = Path(root) / part / shard_name(k)
    sha = write_shard(path, samples, {**attrs, "shard_index": k, "first_index": first},
                      spec.output.image_format, spec.output.jpeg_quality)
    return part, k, sha, len(samples)


def _close_worker():
    for context in _WORKER.get("contexts", {}).values():
        renderer = getattr(context, "renderer", None)
        if renderer is not None:
            renderer.close()
    _WORKER.clear()


class _Executor:
    """Runs shard jobs in this process (``workers == 1``) or in a pool of spawned
    processes, reporting per-sample progress to a callback."""

    def __init__(self, spec, renderer_factory, workers: int, warm: tuple):
        self.workers = workers
        self._tick = None
        if workers == 1:
            class _Tick:
                def put(inner, n):
                    if self._tick is not None:
                        self._tick(n)

            _init_worker(spec, renderer_factory, _Tick())
            self.pool = None
        else:
            ctx = mp.get_context("spawn")  # a fresh interpreter per worker: OpenGL must not cross a fork
            self.queue = ctx.Queue()
            self.pool = ctx.Pool(workers, initializer=_init_worker,
                                 initargs=(spec, renderer_factory, self.queue, warm))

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
        if rec is not None and rec["count"] == expected and file_sha256(path) == rec["sha256"]:
            done[k] = rec
            continue
        try:
            with h5py.File(path, "r") as f:
                ok = (f.attrs.get("spec_hash") == digest and int(f.attrs.get("count", -1)) == expected
                      and int(f.attrs.get("shard_index", -1)) == k and f.attrs.get("part") == plan.name)
        except OSError:
            ok = False
        if ok and rec is None:
            done[k] = _shard_record(plan, k, file_sha256(path), expected)
        else:
            log.warning("%s: damaged or foreign shard, making it again", path)
            path.unlink()
    for path in folder.glob("shard-*.h5"):  # shards beyond this plan (e.g. count lowered)
        k = int(path.stem.split("-")[1])
        if k >= plan.num_shards:
            path.unlink()
    return done


def _shard_record(plan: PartPlan, k: int, sha: str, count: int) -> dict:
    return {"file": f"{plan.name}/{shard_name(k)}", "shard_index": k, "first_index": k * plan.shard_size,
            "count": count, "sha256": sha}


def run_parts(spec: DatasetSpec, plans: list[PartPlan], renderer_factory, workers: int = 1,
              progress: bool = True, overwrite: bool = False, gl: str | None = None,
              root: Path | None = None) -> Path:
    """Make every missing shard of ``plans`` into the spec's output folder and
    record them in its manifest; returns the folder."""
    root = Path(root if root is not None else spec.output.dir)
    # Start the workers first: their start-up overlaps the checks and the model loading here.
    workers = max(1, min(int(workers), sum(p.num_shards for p in plans)))
    executor = _Executor(spec, renderer_factory, workers, tuple((p.name, p.make_context) for p in plans[:1]))
    failed = True
    try:
        root = _run_parts(spec, plans, executor, progress, overwrite, gl, root)
        failed = False
    finally:
        executor.close(failed)
    return root


def _run_parts(spec, plans, executor, progress, overwrite, gl, root) -> Path:
    from tqdm import tqdm

    models = load_spec_models(spec)
    backgrounds = spec_backgrounds(spec)
    assets = {f"obj_{m.info.obj_id}": m.digest for m in models}
    assets["backgrounds"] = backgrounds.digest()
    digest = spec_hash(spec, assets)
    manifest = _check_existing(root, digest, overwrite)
    root.mkdir(parents=True, exist_ok=True)
    if manifest is None:
        manifest = {"format": MANIFEST_FORMAT, "format_version": MANIFEST_FORMAT_VERSION, "name": spec.name,
                    "spec_hash": digest, "spec_file": str(spec.source) if spec.source else None,
                    "spec": spec.to_dict(), "pvnet_data_version": __version__, "assets": assets,
                    "objects": [], "parts": {}}
    manifest["environment"] = _environment(gl)
    (root / "models").mkdir(exist_ok=True)
    manifest["objects"] = []
    for m in models:
        model_file = f"models/obj_{m.info.obj_id:06d}.ply"
        write_ply(root / model_file, m.vertices, m.faces)
        mesh_file = spec.objects[[o.id for o in spec.objects].index(m.info.obj_id)].mesh
        manifest["objects"].append({**m.info.to_json(), "model_file": model_file, "mesh": str(mesh_file),
                                    "units": "m", "num_keypoints": spec.keypoints.count})
    write_manifest(root, manifest)

    for plan in plans:
        entry = manifest["parts"].get(plan.name)
        done = _verified_shards(root, plan, entry, digest)
        entry = manifest["parts"][plan.name] = {"kind": plan.kind, "count": plan.total,
                                                "shard_size": plan.shard_size, **plan.meta,
                                                "complete": False, "shards": sorted(done.values(),
                                                key=lambda s: s["shard_index"])}
        write_manifest(root, manifest)
        todo = [k for k in range(plan.num_shards) if k not in done]
        attrs = {"part": plan.name, "spec_hash": digest, "num_keypoints": spec.keypoints.count + 1}
        jobs = [(plan.name, plan.make_context, k, plan.shard_range(k).start, plan.shard_range(k).stop, attrs,
                 str(root)) for k in todo]
        already = sum(s["count"] for s in done.values())
        bar = tqdm(total=plan.total, initial=already, unit="img", desc=f"{spec.name}/{plan.name}",
                   disable=not progress, smoothing=0.05, dynamic_ncols=True)

        def record(k, sha, count):
            done[k] = _shard_record(plan, k, sha, count)
            entry["shards"] = sorted(done.values(), key=lambda s: s["shard_index"])
            write_manifest(root, manifest)

        try:
            executor.run(jobs, bar.update, record)
        except KeyboardInterrupt:
            bar.close()
            raise DatasetError(root, f"interrupted; {len(done)} of {plan.num_shards} shards of {plan.name} "
                                     "are complete and kept; rerun the same command to make the rest") from None
        bar.close()
        entry["complete"] = len(done) == plan.num_shards
        entry["shards"] = sorted(done.values(), key=lambda s: s["shard_index"])
        write_manifest(root, manifest)
    return root


def render_context(spec, renderer_factory):
    """Worker-side context for the ``renders`` part."""
    from .renders import RenderContext

    models = load_spec_models(spec)
    renderer = renderer_factory()
    for m in models:
        renderer.add_object(m.info.obj_id, m.mesh)
    return RenderContext(spec, models, renderer, spec_backgrounds(spec))


def render_plans(spec: DatasetSpec) -> list[PartPlan]:
    """The parts that ``pvnet-data render`` makes for a spec."""
    total = spec.renders.count * len(spec.objects)
    plans = []
    if total > 0:
        plans.append(PartPlan("renders", "render", total, spec.output.shard_size, render_context,
                              {"per_object": spec.renders.count}))
    return plans


def render_dataset(spec: DatasetSpec, renderer_factory, workers: int = 1, progress: bool = True,
                   overwrite: bool = False, gl: str | None = None) -> Path:
    """``pvnet-data render``: every part the spec asks for, into ``spec.output.dir``."""
    start = time.perf_counter()
    root = run_parts(spec, render_plans(spec), renderer_factory, workers, progress, overwrite, gl)
    log.info("done in %.1f s", time.perf_counter() - start)
    return root
