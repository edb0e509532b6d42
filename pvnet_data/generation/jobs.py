"""Running a generation job: shards planned by the job, made by an executor,
verified, recorded in the manifest, resumable. The engine knows no part: each
part module (renders, composites, truncation, the importers) gives its own
:class:`PartPlan` and a context that makes samples by index.

The job (not a directory scan) assigns shard numbers: shard k of a part holds
samples ``[k * shard_size, (k + 1) * shard_size)``. Every sample is seeded by
its index, so the shards are the same whatever ``workers`` is. Only the main
process writes the manifest, atomically, after every finished shard; a rerun
of the same command verifies what is there, keeps it and makes the rest.
"""

from __future__ import annotations

import logging
import platform
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import cv2
import h5py
import numpy as np

from pvnet_data import __version__
from pvnet_data.assets.models import write_ply
from pvnet_data.errors import DatasetError
from pvnet_data.generation.executors import ShardResult, ShardTask, create_executor
from pvnet_data.progress import progress_bar
from pvnet_data.store.files import file_sha256
from pvnet_data.store.lock import DatasetLock
from pvnet_data.store.manifest import MANIFEST, Manifest, PartEntry, ShardRecord, read_manifest, write_manifest
from pvnet_data.store.outputs import DATASET, SHARD_FILE, SHARD_TEMP, claim_output, remove_ours
from pvnet_data.store.shards import KEYPOINT_ROWS, SHARD_FORMAT_VERSION, ShardReader, read_shard_attrs, shard_name

__all__ = ["PartPlan", "Job", "RunOptions", "run_job"]

log = logging.getLogger(__name__)


@dataclass
class PartPlan:
    """The shards of one part: ``name`` (folder), ``kind``, planned sample count
    (samples may be skipped when ``exact_counts`` is False), shard size, and the
    worker-side ``make_context(payload, renderer_factory)``."""

    name: str
    kind: str
    total: int
    shard_size: int
    make_context: Callable  # (payload, renderer_factory) -> object with make_sample(index) -> Sample | None
    meta: dict = field(default_factory=dict)
    exact_counts: bool = True
    #: With ``exact_counts`` False: the part is not called complete when more
    #: than this share of its planned samples was skipped (None: any share),
    #: with ``skip_hint`` saying what to check.
    max_skipped: float | None = None
    skip_hint: str = ""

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
    name: str
    provenance: dict  #: how it is made (spec, spec_file, assets, source, truncation, import)
    objects: list  #: (ObjectModel, extra manifest fields) per object
    plans: list
    image_format: str = "jpg"
    jpeg_quality: int = 95
    inputs: tuple = ()  #: the files and folders the job reads: never written, never inside the output
    out_option: str = "--out"  #: how the user named ``root``, for messages


@dataclass(frozen=True)
class RunOptions:
    """How a job runs, whatever it makes: none of these changes a sample."""

    workers: int = 1  #: worker processes (or Ray actors)
    progress: bool = True  #: show a progress bar
    overwrite: bool = False  #: replace a data set made from other inputs
    executor: str = "local"  #: 'local' (a process pool) or 'ray'
    ray_address: str | None = None  #: the Ray cluster to join (None: a local one)

    def capped(self, shards: int) -> "RunOptions":
        """These options with no more workers than there are shards (at least one)."""
        return replace(self, workers=max(1, min(int(self.workers), shards)))


def _environment(renderer_factory) -> dict:
    """What the data set was made with, recorded in the manifest; the OpenGL
    platform is the renderer factory's (None for a factory that names none)."""
    return {"python": sys.version.split()[0], "platform": platform.platform(), "numpy": np.__version__,
            "h5py": h5py.__version__, "opencv": cv2.__version__, "gl": getattr(renderer_factory, "gl", None)}


def _check_existing(root: Path, digest: str, overwrite: bool, option: str) -> Manifest | None:
    """The manifest of a resumable run in ``root``, or None to start afresh.
    :func:`~pvnet_data.store.outputs.claim_output` has already refused a folder
    that is not a data set, or one with files of the user's in it."""
    if not (root / MANIFEST).is_file():
        return None
    manifest = read_manifest(root)
    if manifest.spec_hash == digest:
        return manifest
    if not _holds_samples(root, manifest):
        # A run stopped (killed, or an error) before its first shard: nothing of value to lose.
        log.info("%s: a run that made no sample yet (hash %s) is replaced by this one", root, manifest.spec_hash)
        _remove_unmade(root)
        return None
    if not overwrite:
        raise DatasetError(root, f"holds a data set made from other inputs or settings (hash {manifest.spec_hash}, "
                                 f"this one {digest}); choose another {option} or pass --overwrite to replace it")
    remove_ours(root, DATASET)
    return None


def _holds_samples(root: Path, manifest: Manifest) -> bool:
    """Whether the data set in ``root`` holds a shard: recorded in its manifest,
    or a finished file the manifest did not get to record."""
    if any(entry.shards for entry in manifest.parts.values()):
        return True
    return any(SHARD_FILE.fullmatch(p.name) for p in root.glob("*/*.h5"))


def _made_nothing(root: Path) -> bool:
    """Whether ``root`` holds a manifest of ours that records no shard and no shard file."""
    try:
        return not _holds_samples(root, read_manifest(root))
    except Exception:  # no manifest, or one that cannot be read: leave the folder to the next run's checks
        return False


def _remove_unmade(root: Path) -> None:
    """Remove a data set that holds no sample (what a run that stopped before
    its first shard wrote: the manifest, models/, empty part folders), file by
    file as ``--overwrite`` does: nothing that is not ours."""
    remove_ours(root, DATASET)
    for folder in root.iterdir() if root.is_dir() else ():
        if folder.is_dir() and not folder.is_symlink():
            try:
                folder.rmdir()  # an empty part folder; one holding the user's files stays
            except OSError:
                pass


def _verified_shards(root: Path, plan: PartPlan, entry: PartEntry | None, digest: str) -> dict[int, ShardRecord]:
    """Shards of ``plan`` already on disk and whole: listed with a matching checksum,
    or complete files the manifest did not get to record (checked by their attrs)."""
    folder = root / plan.name
    folder.mkdir(parents=True, exist_ok=True)
    for tmp in folder.iterdir():  # a killed writer's temporary shards: only names of ours, never a user's file
        if SHARD_TEMP.fullmatch(tmp.name) and not tmp.is_dir():
            tmp.unlink()
    listed = {s.shard_index: s for s in entry.shards} if entry is not None else {}
    done = {}
    for k in range(plan.num_shards):
        path = folder / shard_name(k)
        if not path.exists():
            continue
        expected = len(plan.shard_range(k))
        rec = listed.get(k)
        attrs = read_shard_attrs(path)
        current = attrs is not None and attrs.get("format_version") == SHARD_FORMAT_VERSION
        if current and rec is not None and (rec.count == expected or not plan.exact_counts) \
                and file_sha256(path) == rec.sha256:
            done[k] = rec
            continue
        count = int(attrs.get("count", -1)) if attrs is not None else -1
        ok = current and (attrs.get("spec_hash") == digest and int(attrs.get("shard_index", -1)) == k
                          and attrs.get("part") == plan.name
                          and (count == expected or (not plan.exact_counts and "skipped" in attrs)))
        skipped = int(attrs.get("skipped", 0)) if attrs is not None else 0
        if ok and rec is None:
            done[k] = _shard_record(plan, k, file_sha256(path), count, skipped)
        else:
            log.warning("%s: damaged or foreign shard, making it again", path)
            path.unlink()
    for path in folder.iterdir():  # shards beyond this plan (e.g. count lowered)
        name = SHARD_FILE.fullmatch(path.name)
        if name and int(name.group(1)) >= plan.num_shards and not path.is_dir():
            path.unlink()
    return done


def _shard_record(plan: PartPlan, k: int, sha: str, count: int, skipped: int = 0) -> ShardRecord:
    return ShardRecord(f"{plan.name}/{shard_name(k)}", k, k * plan.shard_size, count, sha,
                       None if plan.exact_counts else skipped)


def run_job(payload, warm: tuple, build: Callable[[], Job], renderer_factory,
            options: RunOptions = RunOptions()) -> Path:
    """Make every missing shard of the job that ``build`` describes and record
    them in its manifest; returns the data set folder.

    Args:
        payload: what every worker's ``make_context`` gets (a spec or settings; picklable).
        warm: ``(part, make_context)`` pairs that workers build at once, so that
            their start-up overlaps ``build`` (model loading, checks) here.
        build: makes the :class:`Job`, in this process.
        renderer_factory: a picklable callable returning a renderer, called in
            each worker; its ``gl`` (if any) is recorded in the manifest.
        options: how it runs (:class:`RunOptions`).
    """
    runner = create_executor(options.executor, payload, renderer_factory, options.workers, warm,
                             options.ray_address)
    failed = True
    try:
        root = _run(build(), runner, options.progress, options.overwrite, renderer_factory)
        failed = False
    finally:
        runner.close(failed)
    return root


def _start_manifest(job: Job, overwrite: bool, renderer_factory) -> Manifest:
    """The manifest to resume (same digest) or a fresh one; models written."""
    root = job.root
    manifest = _check_existing(root, job.digest, overwrite, job.out_option)
    root.mkdir(parents=True, exist_ok=True)
    if manifest is None:
        manifest = Manifest(job.name, job.digest, __version__, provenance=dict(job.provenance))
    manifest.environment = _environment(renderer_factory)
    files = [f"models/obj_{model.info.obj_id:06d}.ply" for model, _ in job.objects]
    manifest.objects = [{**model.info.to_json(), "model_file": model_file, "units": "m", **extra}
                        for (model, extra), model_file in zip(job.objects, files)]
    _write_manifest(root, manifest)  # first: from now on the folder is marked as a data set of ours
    (root / "models").mkdir(exist_ok=True)
    for (model, _), model_file in zip(job.objects, files):
        try:
            write_ply(root / model_file, model.mesh)
        except OSError as exc:
            raise DatasetError(root / model_file, f"cannot write the model ({exc}); is the disk full?") from None
    return manifest


class _PartRun:
    """Records the shards of one part as they finish, in the manifest and on
    the progress bar."""

    def __init__(self, job: Job, manifest: Manifest, plan: PartPlan, progress: bool):
        self.root, self.manifest, self.plan = job.root, manifest, plan
        self.done = _verified_shards(job.root, plan, manifest.parts.get(plan.name), job.digest)
        self.entry = manifest.parts[plan.name] = PartEntry(plan.kind, plan.total, plan.shard_size, dict(plan.meta))
        already = sum(len(plan.shard_range(k)) for k in self.done)
        self.bar = progress_bar(total=plan.total, initial=already, unit="img", desc=f"{job.root.name}/{plan.name}",
                        disable=not progress, smoothing=0.05, dynamic_ncols=True)
        self.update()

    def tasks(self, job: Job) -> list[ShardTask]:
        models = [m for m, _ in job.objects]
        attrs = {"part": self.plan.name, "spec_hash": job.digest,
                 KEYPOINT_ROWS: max((len(m.info.keypoints_3d) for m in models), default=0)}
        return [ShardTask(self.plan.name, self.plan.make_context, k, self.plan.shard_range(k).start,
                          self.plan.shard_range(k).stop, attrs, str(self.root), job.image_format, job.jpeg_quality)
                for k in range(self.plan.num_shards) if k not in self.done]

    def update(self, final: bool = False) -> None:
        entry = self.entry
        entry.shards = sorted(self.done.values(), key=lambda s: s.shard_index)
        entry.count = sum(s.count for s in entry.shards)
        if not self.plan.exact_counts:
            entry.skipped = sum(s.skipped or 0 for s in entry.shards)
        entry.complete = final and len(self.done) == self.plan.num_shards
        _write_manifest(self.root, self.manifest)

    def record(self, result: ShardResult) -> None:
        self.done[result.shard] = _shard_record(self.plan, result.shard, result.sha256, result.count, result.skipped)
        self.bar.set_postfix_str(f"shards {len(self.done)}/{self.plan.num_shards}")
        self.update()


def _write_manifest(root: Path, manifest: Manifest) -> None:
    try:
        write_manifest(root, manifest)
    except OSError as exc:
        raise DatasetError(root / MANIFEST, f"cannot write the manifest ({exc}); is the disk full? Free some room and "
                                            "run the same command again: the finished shards are kept") from None


def _run(job: Job, runner, progress: bool, overwrite: bool, renderer_factory) -> Path:
    """Run the job in its folder; a run that fails before its first shard
    leaves the folder as it found it (a folder it made is removed again), so
    that the corrected command, whatever its spec, starts there afresh."""
    existed = job.root.exists()
    claim_output(job.root, DATASET, job.inputs, overwrite, job.out_option, resumable=True)
    fresh = not (job.root / MANIFEST).is_file()
    try:
        with DatasetLock(job.root):
            try:
                return _run_locked(job, runner, progress, overwrite, renderer_factory)
            except BaseException as exc:
                if not (fresh and _made_nothing(job.root)):
                    raise
                _remove_unmade(job.root)
                if isinstance(exc, DatasetError) and exc.message.startswith("interrupted"):
                    raise DatasetError(job.root, "interrupted before its first shard was made; nothing is "
                                                 "left") from None
                raise
    finally:
        if not existed:
            try:
                job.root.rmdir()  # only when nothing is left in it
            except OSError:
                pass


def _run_locked(job: Job, runner, progress: bool, overwrite: bool, renderer_factory) -> Path:
    manifest = _start_manifest(job, overwrite, renderer_factory)
    for plan in job.plans:
        part = _PartRun(job, manifest, plan, progress)
        try:
            runner.run(part.tasks(job), part.bar.update, part.record)
        except KeyboardInterrupt:
            raise DatasetError(job.root, f"interrupted; {len(part.done)} of {plan.num_shards} shards of {plan.name} "
                                         "are complete and kept; rerun the same command to make the rest") from None
        finally:
            part.bar.close()
        _check_labels(job.root, plan, part.done)
        _check_skipped(job.root, plan, part.done)
        part.update(final=True)
    return job.root


def _check_skipped(root: Path, plan: PartPlan, done: dict[int, ShardRecord]) -> None:
    """Refuse to call a part complete when most of its planned samples were
    skipped (a spec whose cameras rarely find a view): its shards are kept, and
    the error counts them and says what to check."""
    if plan.max_skipped is None:
        return
    skipped = sum(rec.skipped or 0 for rec in done.values())
    if skipped > plan.max_skipped * plan.total:
        raise DatasetError(root / plan.name, f"{skipped} of {plan.total} planned samples were skipped (the warnings "
                                             "above say why), so the part is not marked complete; "
                                             f"{plan.skip_hint or 'check the spec'}")


def _check_labels(root: Path, plan: PartPlan, done: dict[int, ShardRecord]) -> None:
    """Refuse to call a part complete when most of its samples show no object
    pixel (wrong units, a camera inside or far from the objects): its shards
    are kept, and the error says what to check."""
    empty = total = 0
    for rec in done.values():
        reader = ShardReader(root / rec.file)  # just verified: no second checksum
        try:
            table = reader.instance_table()
            shown = np.zeros(rec.count, bool)
            shown[table["sample"][table["px_count_visib"] > 0]] = True
        finally:
            reader.close()
        empty, total = empty + int(np.count_nonzero(~shown)), total + rec.count
    if total and empty > total / 2:
        raise DatasetError(root / plan.name, f"{empty} of {total} samples show no pixel of any object (empty "
                                             "masks), so the part is not marked complete; check the objects' units "
                                             "and sizes and the camera distances in the spec (objects[].units, "
                                             "*.viewpoints.distance_m): pvnet-data inspect shows the diameters")
