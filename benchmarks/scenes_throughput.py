"""What physically placed scenes cost: images per second of the ``scenes`` part
against the ``renders`` part, where a scene image's time goes (set-up and
physics, amortized over its views, against each view), and a worker's resident
memory over a long loop of scenes; all in one run, on this machine.

    .venv/bin/python benchmarks/scenes_throughput.py [--quick] [--renders 60] [--scene-count 6] [--views 10]
        [--repeat 2] [--setup-scenes 8] [--setup-views 10] [--scenes 500] [--mem-size 320x240]
        [--mem-placement drop|upright] [--trim] [--scenes-set KEY=VALUE ...] [--parts 1,2,3] [--json FILE]

1. **Throughput.** ``pvnet_data.render_dataset`` in this process (1 worker,
   ``RendererFactory.for_spec(spec, gl, 1)``, as the other benchmarks), end to
   end into shards: the demo recipe's renders part (``recipes/demo.yaml``,
   ``composites.count=0``) against the scenes recipe (``recipes/scenes.yaml``:
   3-5 instances of the same object and 3-6 primitives dropped by pybullet,
   shadows), same object, same camera (LINEMOD's K, 640x480), the same shard
   size. Both are warmed up once first (imports, Mesa), then each repetition
   runs both, in alternating order; each ratio is against the renders of its
   own repetition, and the median is printed.
2. **Set-up against views.** One ``SceneContext`` (``scene_context(spec,
   factory)``) of the scenes recipe at 640x480, warmed up on a scene outside
   the timed ones; for each timed scene ``ctx.setup(s)`` (the objects drawn,
   their collision shapes, ``physics.settle``, materials, the room's texture,
   lights), then ``ctx.make_sample(i)`` for each of its views (its ``setup``
   is then cached). The physics alone is timed by wrapping ``settle`` as the
   scenes module calls it (and collision shapes by wrapping
   ``collision_shape``); a view's scene render (``render_scene``) and whole
   silhouettes (``whole_silhouettes``) the same way. A scene's first view also
   uploads its meshes and textures to OpenGL: it is shown apart. The share of
   an image's time that is set-up at V views is ``setup / (setup + V * view)``.
3. **Memory.** In a fresh process of its own (as a worker), one
   ``SceneContext`` making 1 view of each of ``--scenes`` scenes (small
   images, 1-2 instances and 1-2 primitives, dropped), reading its resident
   memory (``VmRSS`` of ``/proc/self/status``) after scenes 1, 10 and every
   25th (scenes 1, 50, 100, 200, 300, 400 and 500 are printed; a least-squares
   line through the readings from scene 50 on gives the growth per scene).
   BlenderProc, the scenes' model, is reported to grow over long loops of
   scenes; this says whether ours does. Then, in the same
   process, ``physics.settle`` alone on the object and two primitives
   (``--physics-calls`` times): what physics leaves behind per scene.
   ``--trim`` also reads it after glibc's ``malloc_trim(0)`` at each reading:
   memory in use, without the freed memory the allocator keeps.

``--quick`` runs all three at tiny sizes (a smoke test, a minute or two); its
figures mean nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _scenes_memory import memory, report_memory

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

DEMO = REPO / "recipes" / "demo.yaml"
SCENES = REPO / "recipes" / "scenes.yaml"


# --- the machine --------------------------------------------------------------------

def machine() -> dict:
    """nproc, the CPU model, memory, load, the commit: what the figures were measured on."""
    info = {"nproc": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
            "cpu_count": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()}
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        models = [ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")]
        info["cpu_model"] = models[0] if models else "unknown"
    except OSError:
        info["cpu_model"] = "unknown"
    try:
        for ln in Path("/proc/meminfo").read_text().splitlines():
            if ln.startswith("MemTotal:"):
                info["mem_total_gib"] = round(int(ln.split()[1]) / 2 ** 20, 1)
    except OSError:
        pass
    info["loadavg_start"] = os.getloadavg()
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=False).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=False).stdout.strip()
        info["commit"] = head + (" (with uncommitted changes)" if dirty else "")
    except OSError:
        info["commit"] = "unknown"
    return info


def gl_renderer() -> str | None:
    """GL_RENDERER of the context current in this process (after a render), if any."""
    try:
        from OpenGL import GL

        name = GL.glGetString(GL.GL_RENDERER)
        return name.decode() if isinstance(name, bytes) else None
    except Exception:  # no current context, or no PyOpenGL: not worth failing a benchmark over
        return None


# --- 1. throughput ------------------------------------------------------------------

def _end_to_end(spec, gl: str, part: str) -> dict:
    from pvnet_data import open_dataset, render_dataset
    from pvnet_data.renderers import RendererFactory

    t0 = time.perf_counter()
    root = render_dataset(spec, RendererFactory.for_spec(spec, gl, 1), workers=1, progress=False)
    dt = time.perf_counter() - t0
    n = len(open_dataset(Path(root) / part, verify=False))
    return {"seconds": dt, "images": n, "img_per_s": n / dt}


def throughput(args, tmp: Path) -> dict:
    from pvnet_data.spec import load_spec

    def renders_spec(count, name):
        return load_spec(DEMO, [f"renders.count={count}", "composites.count=0", f"output.shard_size={args.shard}",
                                f"output.dir={tmp / name}"])

    def scenes_spec(count, views, name):
        return load_spec(SCENES, [f"scenes.count={count}", f"scenes.views={views}", f"output.shard_size={args.shard}",
                                  f"output.dir={tmp / name}", *args.scenes_set])

    print("1. throughput: warm-up", file=sys.stderr)
    _end_to_end(renders_spec(2, "warm-r"), args.gl, "renders")
    _end_to_end(scenes_spec(1, 2, "warm-s"), args.gl, "scenes")
    reps = []
    for rep in range(args.repeat):
        order = ("renders", "scenes") if rep % 2 == 0 else ("scenes", "renders")
        row = {}
        for part in order:
            if part == "renders":
                row[part] = _end_to_end(renders_spec(args.renders, f"r{rep}"), args.gl, "renders")
            else:
                row[part] = _end_to_end(scenes_spec(args.scene_count, args.views, f"s{rep}"), args.gl, "scenes")
            print(f"  repetition {rep + 1}/{args.repeat}: {part} {row[part]['images']} images, "
                  f"{row[part]['img_per_s']:.2f} img/s", file=sys.stderr)
        row["ratio"] = row["scenes"]["img_per_s"] / row["renders"]["img_per_s"]
        row["order"] = list(order)
        reps.append(row)
    med = statistics.median
    return {"renders_img_per_s": med(r["renders"]["img_per_s"] for r in reps),
            "scenes_img_per_s": med(r["scenes"]["img_per_s"] for r in reps),
            "ratio": med(r["ratio"] for r in reps), "renders_asked": args.renders,
            "scenes_asked": args.scene_count * args.views, "repeats": reps}


# --- 2. set-up against views ----------------------------------------------------------

class Timer:
    """Wraps a callable, summing the seconds spent in it."""

    def __init__(self, fn):
        self.fn, self.seconds, self.calls = fn, 0.0, 0

    def __call__(self, *a, **k):
        t0 = time.perf_counter()
        try:
            return self.fn(*a, **k)
        finally:
            self.seconds += time.perf_counter() - t0
            self.calls += 1

    def take(self) -> float:
        s, self.seconds = self.seconds, 0.0
        return s


def setup_vs_views(args) -> dict:
    import pvnet_data.generation.scenes as scenes_mod
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import load_spec

    spec = load_spec(SCENES, [f"scenes.count={args.setup_scenes + 1}", f"scenes.views={args.setup_views}",
                              *args.scenes_set])
    settle, shapes, whole = Timer(scenes_mod.settle), Timer(scenes_mod.collision_shape), Timer(scenes_mod.whole_silhouettes)
    originals = (scenes_mod.settle, scenes_mod.collision_shape, scenes_mod.whole_silhouettes)
    scenes_mod.settle, scenes_mod.collision_shape, scenes_mod.whole_silhouettes = settle, shapes, whole
    try:
        t0 = time.perf_counter()
        ctx = scenes_mod.scene_context(spec, RendererFactory.for_spec(spec, args.gl, 1))
        context_s = time.perf_counter() - t0
        scene_render = Timer(ctx.renderer.render_scene)
        ctx.renderer.render_scene = scene_render
        V = args.setup_views
        warm = args.setup_scenes  # the last scene index: warm-up (GL contexts, shaders), not timed
        print("2. set-up against views: warm-up", file=sys.stderr)
        ctx.setup(warm)
        for v in range(min(V, 2)):
            ctx.make_sample(warm * V + v)
        for t in (settle, shapes, whole, scene_render):
            t.take()
        rows = []
        for s in range(args.setup_scenes):
            t0 = time.perf_counter()
            su = ctx.setup(s)
            setup_s = time.perf_counter() - t0
            row = {"scene": s, "objects": len(su.scene.objects), "targets": len(su.targets),
                   "physics_steps": su.params["physics_steps"], "setup_ms": 1e3 * setup_s,
                   "physics_ms": 1e3 * settle.take(), "shapes_ms": 1e3 * shapes.take(), "views": []}
            for v in range(V):
                t0 = time.perf_counter()
                sample = ctx.make_sample(s * V + v)
                dt = time.perf_counter() - t0
                row["views"].append({"ms": 1e3 * dt, "render_scene_ms": 1e3 * scene_render.take(),
                                     "whole_ms": 1e3 * whole.take(),
                                     "instances": 0 if sample is None else len(sample.instances),
                                     "redraws": None if sample is None else sample.params["view_redraws"]})
            rows.append(row)
            print(f"  scene {s + 1}/{args.setup_scenes}: set-up {row['setup_ms']:.0f} ms (physics "
                  f"{row['physics_ms']:.0f} ms, {row['physics_steps']} steps), views "
                  f"{statistics.mean(v['ms'] for v in row['views']):.0f} ms", file=sys.stderr)
        gl = gl_renderer()
    finally:
        scenes_mod.settle, scenes_mod.collision_shape, scenes_mod.whole_silhouettes = originals
    mean = statistics.mean
    views_all = [v for r in rows for v in r["views"]]
    later = [v for r in rows for v in r["views"][1:]] or views_all
    first = [r["views"][0] for r in rows]
    out = {"context_ms": 1e3 * context_s, "scenes": len(rows), "views_per_scene": V, "gl_renderer": gl,
           "size": f"{spec.camera.width}x{spec.camera.height}",
           "setup_ms": mean(r["setup_ms"] for r in rows),
           "setup_ms_median": statistics.median(r["setup_ms"] for r in rows),
           "physics_ms": mean(r["physics_ms"] for r in rows), "shapes_ms": mean(r["shapes_ms"] for r in rows),
           "physics_steps": mean(r["physics_steps"] for r in rows), "objects": mean(r["objects"] for r in rows),
           "view_ms": mean(v["ms"] for v in views_all), "later_view_ms": mean(v["ms"] for v in later),
           "first_view_ms": mean(v["ms"] for v in first),
           "render_scene_ms": mean(v["render_scene_ms"] for v in views_all),
           "whole_ms": mean(v["whole_ms"] for v in views_all),
           "redraws": mean(v["redraws"] or 0 for v in views_all),
           "skipped": sum(v["redraws"] is None for v in views_all), "rows": rows}
    out["upload_ms"] = out["first_view_ms"] - out["later_view_ms"]  # a scene's first view: meshes, textures to GL
    out["share"] = {}
    for n in sorted({10, 25, V}):
        out["share"][n] = {"setup": out["setup_ms"] / (out["setup_ms"] + n * out["view_ms"]),
                           "physics": out["physics_ms"] / (out["setup_ms"] + n * out["view_ms"]),
                           "image_ms": out["setup_ms"] / n + out["view_ms"]}
    return out


def memory_in_child(args) -> dict:
    """Part 3 in a fresh interpreter, so that its memory is a worker's, not this
    process's after parts 1 and 2."""
    with tempfile.TemporaryDirectory(prefix="scenes-bench-mem-") as tmp:
        out = Path(tmp) / "memory.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--gl", args.gl, "--scenes", str(args.scenes),
               "--mem-size", args.mem_size, "--mem-instances", args.mem_instances,
               "--mem-primitives", args.mem_primitives, "--mem-placement", args.mem_placement,
               "--physics-calls", str(args.physics_calls), "--mem-child", str(out), *(["--trim"] if args.trim else [])]
        subprocess.run(cmd, check=True)
        return json.loads(out.read_text())


# --- the report -----------------------------------------------------------------------

def report(m: dict, tp: dict | None, sv: dict | None, mem: dict | None, args) -> None:
    print()
    print(f"machine: {m['nproc']} CPUs available ({m['cpu_count']} online), {m['cpu_model']}, "
          f"{m.get('mem_total_gib', '?')} GiB; load average {m['loadavg_start'][0]:.2f} at the start, "
          f"{m['loadavg_end'][0]:.2f} at the end; OpenGL {args.gl}"
          + (f" ({sv['gl_renderer']})" if sv and sv.get("gl_renderer") else "")
          + f"; Python {m['python']}; commit {m['commit']}")
    if tp:
        print(f"\n1. throughput, 640x480, 1 worker in this process, end to end into shards "
              f"(median of {args.repeat}, each ratio against the renders of its own repetition)")
        print(f"{'row':<60} {'images':>7} {'img/s':>8} {'x renders':>10}")
        r0 = tp["repeats"][0]
        print(f"{'renders (demo.yaml, composites.count=0), reference':<60} {r0['renders']['images']:7d} "
              f"{tp['renders_img_per_s']:8.2f} {1.0:10.2f}")
        label = f"scenes (scenes.yaml): {args.scene_count} scenes x {args.views} views"
        print(f"{label:<60} {r0['scenes']['images']:7d} {tp['scenes_img_per_s']:8.2f} {tp['ratio']:10.3f}")
        print("  per repetition: " + "; ".join(
            f"renders {r['renders']['img_per_s']:.2f}, scenes {r['scenes']['img_per_s']:.2f} img/s, "
            f"x{r['ratio']:.3f} ({' then '.join(r['order'])})" for r in tp["repeats"]))
    if sv:
        print(f"\n2. a scene image's time, {sv['size']}, one SceneContext, {sv['scenes']} scenes x "
              f"{sv['views_per_scene']} views (means; context made once in {sv['context_ms']:.0f} ms)"
              + (f"; scenes.yaml with {' '.join(args.scenes_set)}" if args.scenes_set else ""))
        print(f"{'per scene: set-up (ctx.setup)':<62} {sv['setup_ms']:9.1f} ms  (median {sv['setup_ms_median']:.1f})")
        print(f"{'  of which physics (physics.settle, pybullet)':<62} {sv['physics_ms']:9.1f} ms  "
              f"({sv['physics_steps']:.0f} steps, {sv['objects']:.1f} objects)")
        print(f"{'  of which collision shapes of the primitives':<62} {sv['shapes_ms']:9.1f} ms")
        print(f"{'per view: ctx.make_sample (all views)':<62} {sv['view_ms']:9.1f} ms")
        print(f"{'  first view of a scene (its meshes, textures to OpenGL)':<62} {sv['first_view_ms']:9.1f} ms")
        print(f"{'  later views':<62} {sv['later_view_ms']:9.1f} ms")
        print(f"{'  of which the scene render (render_scene)':<62} {sv['render_scene_ms']:9.1f} ms")
        print(f"{'  of which whole silhouettes (whole_silhouettes)':<62} {sv['whole_ms']:9.1f} ms")
        print(f"{'  redraws a view':<62} {sv['redraws']:9.2f}     ({sv['skipped']} skipped)")
        for n, sh in sv["share"].items():
            print(f"{f'at views={n}: set-up share of an image (physics share)':<62} {100 * sh['setup']:8.1f} %  "
                  f"({100 * sh['physics']:.1f} %), {sh['image_ms']:.0f} ms an image")
    if mem:
        report_memory(mem)

def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="all three parts at tiny sizes (a smoke test)")
    ap.add_argument("--parts", default="1,2,3", help="which parts to run, e.g. 1,2")
    ap.add_argument("--gl", default="osmesa")
    ap.add_argument("--renders", type=int, default=60, help="1: renders in the reference row")
    ap.add_argument("--scene-count", type=int, default=6, help="1: scenes in the scenes row")
    ap.add_argument("--views", type=int, default=10, help="1: views per scene in the scenes row")
    ap.add_argument("--repeat", type=int, default=2, help="1: repetitions (alternating order), median printed")
    ap.add_argument("--shard", type=int, default=10, help="1: shard size of both rows")
    ap.add_argument("--setup-scenes", type=int, default=8, help="2: scenes timed")
    ap.add_argument("--setup-views", type=int, default=10, help="2: views timed per scene")
    ap.add_argument("--scenes", type=int, default=500, help="3: scenes in the memory loop")
    ap.add_argument("--mem-size", default="320x240", help="3: image size, WxH")
    ap.add_argument("--mem-instances", default="[1, 2]", help="3: scenes.instances")
    ap.add_argument("--mem-primitives", default="[1, 2]", help="3: scenes.distractors.primitives")
    ap.add_argument("--mem-placement", default="drop", choices=("drop", "upright"), help="3: scenes.placement")
    ap.add_argument("--trim", action="store_true",
                    help="3: after each reading, glibc's malloc_trim(0) and a second reading: memory in use, "
                         "without the free memory the allocator keeps (the next readings follow a trim)")
    ap.add_argument("--physics-calls", type=int, default=200,
                    help="3: calls of physics.settle alone after the loop, for its memory (0: none)")
    ap.add_argument("--scenes-set", action="append", default=[], metavar="KEY=VALUE",
                    help="1, 2: an override of the scenes recipe, as pvnet-data's --set (repeatable), "
                         "e.g. scenes.lights.shadows=false")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--mem-child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.quick:
        args.renders, args.scene_count, args.views, args.repeat = 6, 2, 2, 1
        args.setup_scenes, args.setup_views = 2, 3
        args.scenes, args.mem_size, args.physics_calls = min(args.scenes, 12), "160x120", min(args.physics_calls, 5)
    parts = {int(p) for p in args.parts.split(",") if p.strip()}
    if args.mem_child is not None:  # part 3 in a fresh process of its own, as a worker
        args.mem_child.write_text(json.dumps(memory(args)))
        return

    m = machine()
    tp = sv = mem = None
    with tempfile.TemporaryDirectory(prefix="scenes-bench-") as tmp:
        if 1 in parts:
            tp = throughput(args, Path(tmp))
    if 2 in parts:
        sv = setup_vs_views(args)
    if 3 in parts:
        mem = memory_in_child(args)
    m["loadavg_end"] = os.getloadavg()
    report(m, tp, sv, mem, args)
    cmd = "python benchmarks/scenes_throughput.py " + " ".join(sys.argv[1:])
    print(f"\n(command: {cmd.strip()})")
    if args.json:
        args.json.write_text(json.dumps({"machine": m, "throughput": tp, "setup_vs_views": sv, "memory": mem,
                                         "argv": sys.argv[1:]}, indent=1, default=str))


if __name__ == "__main__":
    main()
