"""The job of ``pvnet-data render``: every part a spec asks for (renders,
composites when it has a ``composites:`` section, scenes when it has a
``scenes:`` one), into ``spec.output.dir``."""

from __future__ import annotations

import logging
import time
from pathlib import Path

from pvnet_data.assets.backgrounds import spec_backgrounds
from pvnet_data.assets.models import spec_models, spec_symmetries
from pvnet_data.generation.composites import composites_assets, composites_plan
from pvnet_data.generation.jobs import Job, PartPlan, RunOptions, run_job
from pvnet_data.generation.plausibility import check_object_sizes
from pvnet_data.generation.renders import renders_plan
from pvnet_data.generation.scenes import scenes_assets, scenes_plan
from pvnet_data.spec import DatasetSpec, spec_hash
from pvnet_data.store.dataset import dataset_root

__all__ = ["spec_plans", "spec_job", "spec_inputs", "render_dataset"]

log = logging.getLogger(__name__)


def spec_plans(spec: DatasetSpec) -> list[PartPlan]:
    """The parts that ``pvnet-data render`` makes for a spec."""
    return [p for p in (renders_plan(spec), composites_plan(spec), scenes_plan(spec)) if p is not None]


def spec_job(spec: DatasetSpec, plans: list[PartPlan] | None = None) -> Job:
    """The job of ``pvnet-data render``: models and assets loaded, digest
    computed; ``plans`` are :func:`spec_plans` (made here when not given)."""
    models = spec_models(spec)
    check_object_sizes(spec, models)
    assets = {f"obj_{m.info.obj_id}": m.digest for m in models}
    backgrounds = spec_backgrounds(spec)
    backgrounds.warn_unreadable()
    assets["backgrounds"] = backgrounds.digest()
    assets.update(composites_assets(spec))
    assets.update(scenes_assets(spec))
    objects = [(m, {"mesh": str(o.mesh), "num_keypoints": spec.keypoints.count, **spec_symmetries(o)})
               for m, o in zip(models, spec.objects)]
    return Job(root=Path(spec.output.dir), digest=spec_hash(spec, assets), name=spec.name,
               provenance={"spec_file": str(spec.source) if spec.source else None, "spec": spec.to_dict(),
                           "assets": assets},
               objects=objects, plans=spec_plans(spec) if plans is None else plans,
               image_format=spec.output.image_format,
               jpeg_quality=spec.output.jpeg_quality, inputs=spec_inputs(spec), out_option="output.dir")


def spec_inputs(spec: DatasetSpec) -> tuple[Path, ...]:
    """The files and folders ``pvnet-data render`` reads for a spec: its file,
    meshes, background and distractor folders, and a data set composites cut from."""
    paths = [spec.source] + [spec.resolve(o.mesh) for o in spec.objects]
    if spec.backgrounds.dir is not None:
        paths.append(spec.resolve(spec.backgrounds.dir))
    comp = spec.composites
    if comp is not None:
        for folder in (comp.distractors.dir, comp.distractors.bop_models):
            if folder is not None:
                paths.append(spec.resolve(folder))
        if comp.source != "render":
            paths.append(dataset_root(spec.resolve(Path(comp.source))))
    if spec.scenes is not None:
        sc = spec.scenes
        for folder in (sc.room.textures_dir, sc.distractors.dir, sc.distractors.bop_models):
            if folder is not None:
                paths.append(spec.resolve(folder))
    return tuple(p for p in paths if p is not None)


def render_dataset(spec: DatasetSpec, renderer_factory, workers: int = 1, progress: bool = True,
                   overwrite: bool = False, executor: str = "local", ray_address: str | None = None) -> Path:
    """``pvnet-data render``: every part the spec asks for, into ``spec.output.dir``.

    Args:
        spec: the loaded dataset spec.
        renderer_factory: a picklable callable returning a renderer (see
            ``renderers/``; ``RendererFactory.for_spec``); its OpenGL platform
            is recorded in the manifest.
        workers: worker processes (the output is the same whatever it is).
        progress: show a progress bar.
        overwrite: replace a data set made from another spec.
        executor: 'local' (a process pool) or 'ray' (actors on a Ray cluster).
        ray_address: the Ray cluster to join.
    """
    start = time.perf_counter()
    plans = spec_plans(spec)
    options = RunOptions(workers, progress, overwrite, executor, ray_address).capped(sum(p.num_shards for p in plans))
    warm = tuple((p.name, p.make_context) for p in plans[:1])
    root = run_job(spec, warm, lambda: spec_job(spec, plans), renderer_factory, options)
    log.info("done in %.1f s", time.perf_counter() - start)
    return root
