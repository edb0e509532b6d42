"""Composites per second at 640x480, per blending mode, and truncation samples
per second, each end to end into shards (worker start-up included), with plain
renders measured in the same run as the reference.

    .venv/bin/python benchmarks/composite_throughput.py [--count 200] [--workers 2] [--gl osmesa] [--repeat 3]

    .venv/bin/python benchmarks/composite_throughput.py --stages 150   # where a composite's time goes

Rows: renders (the demo recipe's renders part, the reference, 1.0x); composites
of the speed issue's bar (issue #31: 2 to 4 instances, 0 to 2 distractors,
every blending mode), fresh and from an instance pool; composites
of the recipe's own mix, 1 to 4 instances and 0 to 2 distractors (the speed
issue's setting; the distractors are a sphere of 5,120 triangles and a box,
written by the benchmark), with every blending mode drawn at random, fresh and
from an instance pool (``composites.pool: {uses: 8, block: 64}``: each
rendered instance pasted into 8 composites on average); pooled without
distractors (the demo recipe as shipped has no distractor folder); fresh and
pooled for 3 to 5 instances without distractors (the heavier setting of the
earlier passes);
then, for 3 to 5 instances, one blending mode each, and all modes with
``renders.shading=phong``; truncation of the renders into 256x256 windows
keeping 40 to 60 % of the object. Each repetition measures every row in turn;
each ratio is against the renders of its own repetition, and the median over
the repetitions is printed. ``render_throughput.py --composites N`` runs the
quick set (renders, the seven composite rows of all modes, truncation) in its
own run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

ALL = "[none, gaussian, box, motion, poisson]"
POOL = "composites.pool={uses: 8, block: 64}"
RECIPE_MIX = ["composites.instances=[1, 4]", "composites.distractors.count=[0, 2]"]  # + distractors.dir
HEAVY = ["composites.instances=[3, 5]"]
BAR_MIX = ["composites.instances=[2, 4]", "composites.distractors.count=[0, 2]"]  # issue #31's bar
#: (label, overrides) of the composite rows; the first QUICK are the quick set.
ROWS = [("2-4 instances + 0-2 distractors, all modes (issue #31's bar)", BAR_MIX + [f"composites.blending={ALL}"]),
        ("2-4 instances + 0-2 distractors, all modes, pool of 8 uses", BAR_MIX + [f"composites.blending={ALL}", POOL]),
        ("1-4 instances + 0-2 distractors, all modes at random", RECIPE_MIX + [f"composites.blending={ALL}"]),
        ("1-4 instances + 0-2 distractors, all modes, pool of 8 uses",
         RECIPE_MIX + [f"composites.blending={ALL}", POOL]),
        ("1-4 instances, no distractors (demo.yaml as shipped), pool of 8 uses",
         ["composites.instances=[1, 4]", f"composites.blending={ALL}", POOL]),
        ("3-5 instances, all modes at random", HEAVY + [f"composites.blending={ALL}"]),
        ("3-5 instances, all modes, pool of 8 uses", HEAVY + [f"composites.blending={ALL}", POOL])]
QUICK = 7
ROWS += [(f"3-5 instances, {m}", HEAVY + [f"composites.blending=[{m}]"])
         for m in ("none", "gaussian", "box", "motion", "poisson")]
ROWS += [("3-5 instances, all modes, shading phong", HEAVY + [f"composites.blending={ALL}", "renders.shading=phong"])]


def write_distractors(folder: Path) -> Path:
    """Two distractor meshes in metres: a sphere of 5,120 triangles and a box."""
    import trimesh

    folder.mkdir(parents=True, exist_ok=True)
    trimesh.creation.icosphere(subdivisions=4, radius=0.04).export(folder / "sphere.ply")
    trimesh.creation.box(extents=[0.08, 0.05, 0.03]).export(folder / "box.ply")
    return folder


def composite_rows(count: int, workers: int, gl: str, tmp: Path, quick: bool = False) -> list[dict]:
    """One repetition: every row timed end to end, ratios against its renders row."""
    from pvnet_data import render_dataset
    from pvnet_data.generation.truncation import TruncateSettings, truncate_dataset
    from pvnet_data.spec import load_spec
    from renderers import RendererFactory

    factory = RendererFactory(gl, 1)
    recipe = REPO / "recipes" / "demo.yaml"
    tmp.mkdir(parents=True, exist_ok=True)
    rows = []

    def timed(label, fn, n):
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        rows.append({"row": label, "images": n, "seconds": dt, "img_per_s": n / dt})
        print(f"  {label}: {n / dt:.1f} img/s", file=sys.stderr)

    shard = max(8, count // (4 * workers))
    base = [f"output.shard_size={shard}", f"renders.count={count}"]
    renders = load_spec(recipe, base + [f"output.dir={tmp / 'renders'}", "composites.count=0"])
    timed("renders (reference)", lambda: render_dataset(renders, factory, workers, progress=False), count)
    distractors = write_distractors(tmp / "distractors")
    for label, extra in ROWS[:QUICK] if quick else ROWS:
        if any(e.startswith("composites.distractors") for e in extra):
            extra = extra + [f"composites.distractors.dir={distractors}"]
        if not any(e.startswith("composites.pool") for e in extra):  # fresh, whatever the recipe's default
            extra = extra + ["composites.pool=null"]
        name = "c-" + "".join(c if c.isalnum() else "_" for c in label)
        spec = load_spec(recipe, [f"output.shard_size={shard}", "renders.count=0", f"composites.count={count}",
                                  *extra, f"output.dir={tmp / name}"])
        timed(f"composites, {label}", lambda spec=spec: render_dataset(spec, RendererFactory.for_spec(spec, gl, 1),
                                                                       workers, progress=False), count)
    settings = TruncateSettings(tmp / "renders", tmp / "trunc", (0.4, 0.6), (256, 256), shard_size=shard)
    timed("truncation of the renders, 256x256", lambda: truncate_dataset(settings, factory, workers, progress=False),
          count)
    ref = rows[0]["img_per_s"]
    for r in rows:
        r["ratio"] = r["img_per_s"] / ref
    return rows


def _timer(totals: dict, calls: dict, obj, name: str, label, undo: list) -> None:
    """Wrap ``obj.name`` so that its time adds to ``totals[label]`` (``label`` a
    string, or a function of the call's arguments that gives one); ``undo``
    gets what puts it back."""
    fn = getattr(obj, name)
    undo.append((obj, name, fn))

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            key = label(args) if callable(label) else label
            totals[key] = totals.get(key, 0.0) + time.perf_counter() - t0
            calls[key] = calls.get(key, 0) + 1

    setattr(obj, name, timed)


def stage_rows(count: int, gl: str, pool: bool, tmp: Path) -> dict:
    """Where a composite's time goes, in one process: ``count`` composites of
    issue #31's bar (fresh or from a pool of 8 uses), each stage timed by
    wrapping it, against the renders of the same spec; each set's shard
    writing (encoding) timed apart."""
    import pvnet_data.generation.composites as comp
    from pvnet_data.generation.renders import render_context
    from pvnet_data.spec import load_spec
    from pvnet_data.store.shards import write_shard
    from renderers import RendererFactory

    over = BAR_MIX + [f"composites.blending={ALL}", f"composites.distractors.dir={write_distractors(tmp / 'd')}",
                      f"composites.count={count}", f"renders.count={count}", POOL if pool else "composites.pool=null"]
    spec = load_spec(REPO / "recipes" / "demo.yaml", over)
    totals, calls, undo = {}, {}, []
    ctx = comp.composite_context(spec, RendererFactory.for_spec(spec, gl, 1))
    rctx = render_context(spec, RendererFactory.for_spec(spec, gl, 1))
    for i in range(2):  # warm: contexts of the common tile sizes
        ctx.make_sample(i), rctx.make_sample(i)
    if ctx.pool is not None:
        ctx.pool = comp.InstancePool(spec, ctx.renderer, ctx.models, ctx.distractors)  # entries rendered anew
        _timer(totals, calls, ctx.pool, "_render", "pool renders", undo)
    _timer(totals, calls, comp, "render_object",
           lambda a: "instance renders" if a[1].info.obj_id < comp.DISTRACTOR_ID_BASE else "distractor renders", undo)
    for name, label in (("turn_camera", "pool turns (warp)"), ("occlude_by_depth", "occlusion"),
                        ("instance_annotation", "annotation"), ("add_keypoint_flags", "annotation"),
                        ("pose_from_view", "poses")):
        _timer(totals, calls, comp, name, label, undo)
    _timer(totals, calls, comp, "paste", lambda a: "blending, poisson" if a[3] == "poisson" else "blending, others",
           undo)
    _timer(totals, calls, ctx.backgrounds, "sample", "background", undo)
    try:
        t0 = time.perf_counter()
        made = [ctx.make_sample(i) for i in range(count)]
        seconds = time.perf_counter() - t0
    finally:
        for obj, name, fn in reversed(undo):
            setattr(obj, name, fn)
    t0 = time.perf_counter()
    renders = [rctx.make_sample(i) for i in range(count)]
    render_seconds = time.perf_counter() - t0
    attrs = {"part": "bench", "spec_hash": "bench", "num_keypoints": len(ctx.models[0].info.keypoints_3d)}  # K + 1 rows
    encode = []
    for name, samples in (("c", made), ("r", renders)):
        t0 = time.perf_counter()
        write_shard(tmp / f"{name}.h5", samples, dict(attrs))
        encode.append(time.perf_counter() - t0)
    return {"seconds": seconds, "render_seconds": render_seconds, "encode": encode, "totals": totals,
            "calls": calls, "count": count}


def print_stages(st: dict, pool: bool) -> None:
    n, sec, (enc_c, enc_r) = st["count"], st["seconds"], st["encode"]
    ratio = (st["render_seconds"] + enc_r) / (sec + enc_c)
    print(f"{'pool of 8 uses' if pool else 'fresh'}: a composite {sec / n * 1e3:.1f} ms + its shard "
          f"{enc_c / n * 1e3:.1f} ms, a render {st['render_seconds'] / n * 1e3:.1f} ms + {enc_r / n * 1e3:.1f} ms: "
          f"composites {ratio:.2f}x renders")
    rest = sec - sum(st["totals"].values())
    for key, value in sorted(st["totals"].items(), key=lambda kv: -kv[1]) + [("the rest", rest)]:
        each = f"({st['calls'][key] / n:.2f} a composite)" if key in st["calls"] else ""
        print(f"  {key:<22} {value / n * 1e3:6.2f} ms {100 * value / sec:5.1f} % {each}")


def summarize(reps: list[list[dict]]) -> list[dict]:
    """The median of each row's img/s and ratio over the repetitions."""
    out = []
    for k, first in enumerate(reps[0]):
        per = [rep[k] for rep in reps]
        out.append({"row": first["row"], "images": first["images"],
                    "img_per_s": statistics.median(p["img_per_s"] for p in per),
                    "ratio": statistics.median(p["ratio"] for p in per),
                    "repeats": [{"img_per_s": p["img_per_s"], "ratio": p["ratio"]} for p in per]})
    return out


def print_rows(rows: list[dict], count: int, workers: int, gl: str, repeat: int) -> None:
    print(f"{'row':<84} {'img/s':>7} {'x renders':>10}")
    for r in rows:
        print(f"{r['row']:<84} {r['img_per_s']:7.1f} {r['ratio']:10.2f}")
    print(f"({count} images of 640x480 per row, {workers} workers, {gl}; median of {repeat} repetitions, "
          "each ratio against the renders of its own repetition)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=200, help="images per row")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--gl", default="osmesa")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true",
                    help="renders, the seven composite rows of all modes (fresh and pooled), truncation only")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--stages", type=int, default=0, metavar="N",
                    help="instead: where the time of N composites of issue #31's bar goes, fresh and pooled, "
                         "in one process (each stage timed by wrapping it), against renders of the same spec")
    args = ap.parse_args()
    if args.stages:
        with tempfile.TemporaryDirectory() as tmp:
            for pool in (False, True):
                print_stages(stage_rows(args.stages, args.gl, pool, Path(tmp)), pool)
        return
    with tempfile.TemporaryDirectory() as tmp:
        reps = [composite_rows(args.count, args.workers, args.gl, Path(tmp) / f"rep-{k}", args.quick)
                for k in range(args.repeat)]
    rows = summarize(reps)
    print_rows(rows, args.count, args.workers, args.gl, args.repeat)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
