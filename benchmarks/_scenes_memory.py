"""Part 3 of ``benchmarks/scenes_throughput.py`` (a worker's resident memory
over a long loop of scenes, and what ``physics.settle`` alone leaves a call),
kept apart so that each file stays readable; it is imported by that script,
not run on its own. Its docstring says what part 3 measures."""

from __future__ import annotations

import gc
import json
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCENES = REPO / "recipes" / "scenes.yaml"
#: The recipes' camera (LINEMOD's), 640x480; smaller sizes scale it.
K640 = [[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]]


def rss_mib() -> tuple[float, float]:
    """(VmRSS, VmHWM) of this process, MiB."""
    fields = {}
    for ln in Path("/proc/self/status").read_text().splitlines():
        if ln.startswith(("VmRSS:", "VmHWM:")):
            key, value = ln.split(":", 1)
            fields[key] = int(value.split()[0]) / 1024.0
    return fields.get("VmRSS", float("nan")), fields.get("VmHWM", float("nan"))


def camera_overrides(size: str) -> list[str]:
    """``camera.*`` overrides for ``WxH``, K scaled from the recipes' 640x480."""
    w, h = (int(x) for x in size.lower().split("x"))
    sx, sy = w / 640.0, h / 480.0
    K = [[K640[0][0] * sx, 0.0, K640[0][2] * sx], [0.0, K640[1][1] * sy, K640[1][2] * sy], [0.0, 0.0, 1.0]]
    return [f"camera.width={w}", f"camera.height={h}", f"camera.K={json.dumps(K)}"]


def memory(args) -> dict:
    from pvnet_data.generation.scenes import scene_context
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import load_spec

    N = args.scenes
    spec = load_spec(SCENES, [f"scenes.count={N}", "scenes.views=1", f"scenes.instances={args.mem_instances}",
                              f"scenes.distractors.primitives={args.mem_primitives}",
                              f"scenes.placement={args.mem_placement}", *camera_overrides(args.mem_size)])
    marks = sorted({m for m in (1, 10, *range(25, N + 1, 25), N) if m <= N})
    ctx = scene_context(spec, RendererFactory.for_spec(spec, args.gl, 1))
    trim = None
    if args.trim:
        import ctypes

        trim = ctypes.CDLL("libc.so.6").malloc_trim
    rows, skipped = [], 0
    t_start = t_mark = time.perf_counter()
    last = 0
    print(f"3. memory: {N} scenes of 1 view, {args.mem_size}, placement {args.mem_placement}", file=sys.stderr)
    for s in range(N):
        if ctx.make_sample(s) is None:
            skipped += 1
        if s + 1 in marks:
            now = time.perf_counter()
            rss, hwm = rss_mib()
            rows.append({"scene": s + 1, "rss_mib": rss, "hwm_mib": hwm,
                         "s_per_scene": (now - t_mark) / (s + 1 - last), "elapsed_s": now - t_start,
                         "gc_objects": len(gc.get_objects())})
            if trim is not None:  # what is in use: glibc gives back the free memory it keeps
                trim(0)
                rows[-1]["trimmed_mib"] = rss_mib()[0]
            t_mark, last = time.perf_counter(), s + 1
            print(f"  after scene {s + 1}: RSS {rss:.1f} MiB (peak {hwm:.1f}), "
                  f"{rows[-1]['s_per_scene']:.2f} s a scene", file=sys.stderr)
    out = {"scenes": N, "size": args.mem_size, "placement": args.mem_placement, "instances": args.mem_instances,
           "primitives": args.mem_primitives, "skipped": skipped, "rows": rows,
           "seconds": time.perf_counter() - t_start}
    by = {r["scene"]: r for r in rows}
    ref = by.get(50) or rows[0]
    end = rows[-1]
    out["growth_mib"] = end["rss_mib"] - ref["rss_mib"]
    out["growth_from"] = ref["scene"]
    # The slope of a least-squares line through every reading from scene 50 on
    # (RSS moves up and down with the allocator: two readings alone mislead).
    fit = [r for r in rows if r["scene"] >= ref["scene"]]

    def slope(key):
        if len(fit) < 2:
            return float("nan")
        xs, ys = [r["scene"] for r in fit], [r[key] for r in fit]
        mx, my = statistics.mean(xs), statistics.mean(ys)
        return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)

    out["kib_per_scene"] = 1024 * slope("rss_mib")
    out["fitted_growth_mib"] = slope("rss_mib") * (end["scene"] - ref["scene"])
    # Flat: the fitted line rises by less than 3 % of the resident memory (or 16 MiB) from scene 50 to the last.
    out["flat"] = bool(out["fitted_growth_mib"] < max(16.0, 0.03 * ref["rss_mib"]))
    if args.trim:
        out["trimmed_kib_per_scene"] = 1024 * slope("trimmed_mib")
        out["trimmed_growth_mib"] = slope("trimmed_mib") * (end["scene"] - ref["scene"])
        out["trimmed_flat"] = bool(out["trimmed_growth_mib"] < max(16.0, 0.03 * ref["trimmed_mib"]))
    out["physics_alone"] = physics_memory(ctx, spec, min(args.physics_calls, N), trim)
    return out


def physics_memory(ctx, spec, calls: int, trim=None) -> dict:
    """Resident memory that ``physics.settle`` alone leaves per call: the
    loop's own object shape and two primitives, settled ``calls`` times after
    a few warm-up calls, in the same process after the loop. With ``trim``
    (glibc's ``malloc_trim``), both readings follow a trim: memory in use, so
    that the heap refilling after the loop's last trim is not counted."""
    import numpy as np

    from pvnet_data.generation.physics import Room, collision_shape, settle
    from pvnet_data.generation.scene import primitive_mesh

    if calls <= 0:
        return {}
    sc = spec.scenes
    rng = np.random.default_rng(1)
    shapes = [collision_shape(ctx.models[0].mesh, "object")]
    shapes += [collision_shape(primitive_mesh(rng, sc.distractors.primitive_size_m)[0], "primitive") for _ in range(2)]
    room = Room(sc.room.size_m, sc.spawn_side_m)
    vertices = sum(len(s.vertices_body) for s in shapes)
    for k in range(5):
        settle(shapes, room, k, sc.placement)

    def reading():
        gc.collect()
        if trim is not None:
            trim(0)
        return rss_mib()[0], len(gc.get_objects())

    (r0, n0), t0 = reading(), time.perf_counter()
    for k in range(calls):
        settle(shapes, room, 100 + k, sc.placement)
    dt = time.perf_counter() - t0
    r1, n1 = reading()
    return {"calls": calls, "vertices_per_call": vertices, "kib_per_call": 1024 * (r1 - r0) / calls,
            "gc_objects_per_call": (n1 - n0) / calls, "ms_per_call": 1e3 * dt / calls,
            "placement": sc.placement, "in_use": trim is not None}



def report_memory(mem: dict) -> None:
    """Part 3's figures, printed."""
    print(f"\n3. resident memory of one SceneContext, 1 view of each of {mem['scenes']} scenes, {mem['size']}, "
          f"{mem['instances']} instances, {mem['primitives']} primitives, placement {mem['placement']} "
          f"({mem['seconds']:.0f} s, {mem['skipped']} views skipped)")
    trimmed = "trimmed_mib" in mem["rows"][0]
    print(f"{'after scene':>11} {'VmRSS MiB':>10} {'VmHWM MiB':>10} {'s a scene':>10} {'gc objects':>11}"
          + (f" {'after malloc_trim':>18}" if trimmed else ""))
    shown = {1, 50, 100, 200, 300, 400, 500, mem["scenes"]}
    for r in mem["rows"]:
        if r["scene"] not in shown:
            continue
        print(f"{r['scene']:11d} {r['rss_mib']:10.1f} {r['hwm_mib']:10.1f} {r['s_per_scene']:10.2f} "
              f"{r['gc_objects']:11d}" + (f" {r['trimmed_mib']:18.1f}" if trimmed else ""))
    verdict = "flat" if mem["flat"] else "GROWS"
    print(f"  {verdict}: {mem['growth_mib']:+.1f} MiB from scene {mem['growth_from']} to {mem['scenes']}; "
          f"a line through the {sum(r['scene'] >= mem['growth_from'] for r in mem['rows'])} readings from "
          f"scene {mem['growth_from']} on rises {mem['kib_per_scene']:+.1f} KiB a scene "
          f"({mem['fitted_growth_mib']:+.1f} MiB)")
    if trimmed:
        verdict = "flat" if mem["trimmed_flat"] else "GROWS"
        print(f"  after malloc_trim(0) at each reading (memory in use): {verdict}, a line from scene "
              f"{mem['growth_from']} on rises {mem['trimmed_kib_per_scene']:+.1f} KiB a scene "
              f"({mem['trimmed_growth_mib']:+.1f} MiB)")
    ph = mem.get("physics_alone") or {}
    if ph:
        print(f"  physics.settle alone ({ph['placement']}), {ph['calls']} calls on the object and 2 primitives "
              f"({ph['vertices_per_call']} hull vertices): {ph['kib_per_call']:+.1f} KiB"
              + (" (in use, after malloc_trim)" if ph.get("in_use") else "") + " and "
              f"{ph['gc_objects_per_call']:+.1f} Python objects left a call, {ph['ms_per_call']:.0f} ms a call")
