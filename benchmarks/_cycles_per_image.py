"""Part 1 of ``benchmarks/cycles_throughput.py``: seconds per image, ours
against the plain bpy loop, for one object (full frame and tile) and for a
placed scene."""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

from _cycles_common import (DEMO_OBJ, OBJ_ID, SCENES, WARM_INDEX, PlainBpy, Poses, compare_images, cpu_s,
                            cycles_settings, gl_renderer, material_of, new_ours, parse_size, plain_job, rss_mib,
                            size_overrides)


# --- 1. seconds per image ---------------------------------------------------------------

def per_image(args, poses: Poses, samples: int, tmp: Path) -> dict:
    from pvnet_data.generation.tiles import render_object

    settings = cycles_settings(args, samples)
    print(f"1. {samples} samples, {poses.width}x{poses.height}: starting both", file=sys.stderr)
    t0 = time.perf_counter()
    ours = new_ours(settings)
    ours.add_object(OBJ_ID, poses.model.mesh)
    R, t, lighting = poses.draw(WARM_INDEX)
    ours.render(OBJ_ID, R, t, poses.K, poses.width, poses.height, lighting)
    ours_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    plain = PlainBpy(settings, args.plain_output, args.plain_persistent)
    plain.ask({"op": "object", "path": str(DEMO_OBJ), **material_of(poses.model.mesh)})
    plain.ask({"op": "render", "jobs": [plain_job(ours, poses, R, t, lighting)]})
    plain_first = time.perf_counter() - t0
    if args.tile:
        render_object(ours, poses.model, R, t, poses.K, poses.width, poses.height, lighting)
    sides = ("ours", "plain", "tile") if args.tile else ("ours", "plain")
    reps, check = [], None
    try:
        for rep in range(args.repeat):
            row = {"ours_s": [], "plain_s": [], "ours_cpu_s": [], "plain_cpu_s": [], "plain_parts": [], "tile_s": [],
                   "tile_px": [], "orders": []}
            for k in range(args.images):
                index = rep * args.images + k
                R, t, lighting = poses.draw(index)
                turn = index % len(sides)  # who goes first turns from pair to pair
                order = sides[turn:] + sides[:turn]
                row["orders"].append(list(order))
                for side in order:
                    if side == "ours":
                        c0 = cpu_s() + cpu_s(ours.process.pid)
                        t0 = time.perf_counter()
                        out = ours.render(OBJ_ID, R, t, poses.K, poses.width, poses.height, lighting)
                        row["ours_s"].append(time.perf_counter() - t0)
                        row["ours_cpu_s"].append(cpu_s() + cpu_s(ours.process.pid) - c0)
                        if index == 0:
                            first_ours = (out.rgb.copy(), out.mask.copy())
                    elif side == "tile":
                        t0 = time.perf_counter()
                        render_object(ours, poses.model, R, t, poses.K, poses.width, poses.height, lighting)
                        row["tile_s"].append(time.perf_counter() - t0)
                        row["tile_px"].append(int(ours.last_index.shape[0]))
                    else:
                        job = plain_job(ours, poses, R, t, lighting)
                        if index == 0:
                            job["dump"] = str(tmp / "plain0.npy")
                        c0 = cpu_s(plain.proc.pid)
                        answer = plain.ask({"op": "render", "jobs": [job]})["images"][0]
                        row["plain_cpu_s"].append(cpu_s(plain.proc.pid) - c0)
                        row["plain_s"].append(answer["s"])
                        row["plain_parts"].append(answer)
            row["pair_ratios"] = [o / p for o, p in zip(row["ours_s"], row["plain_s"])]
            row["cpu_pair_ratios"] = [o / p for o, p in zip(row["ours_cpu_s"], row["plain_cpu_s"])]
            row["ours_median_s"] = statistics.median(row["ours_s"])
            row["plain_median_s"] = statistics.median(row["plain_s"])
            row["ratio"] = row["ours_median_s"] / row["plain_median_s"]
            if args.tile:
                row["tile_median_s"] = statistics.median(row["tile_s"])
                row["tile_pair_ratios"] = [o / p for o, p in zip(row["tile_s"], row["plain_s"])]
            if rep == 0:
                check = compare_images(*first_ours, np.load(tmp / "plain0.npy"))
            reps.append(row)
            print(f"  repetition {rep + 1}/{args.repeat}: ours {row['ours_median_s']:.2f} s, plain "
                  f"{row['plain_median_s']:.2f} s an image (medians), ours/plain "
                  f"{', '.join(f'{x:.3f}' for x in row['pair_ratios'])} (CPU time "
                  f"{', '.join(f'{x:.3f}' for x in row['cpu_pair_ratios'])})"
                  + (f"; tile {row['tile_median_s']:.2f} s" if args.tile else ""), file=sys.stderr)
        worker_rss, ours_rss, plain_rss = rss_mib(ours.process.pid), rss_mib(), plain.rss()
        gl = gl_renderer()
        blender = ours.blender_version
    finally:
        ours.close()
        plain.close()
    med = statistics.median
    pairs = [x for r in reps for x in r["pair_ratios"]]
    out = {"samples": samples, "size": f"{poses.width}x{poses.height}", "images_per_rep": args.images,
           "ours_s": med(x for r in reps for x in r["ours_s"]), "plain_s": med(x for r in reps for x in r["plain_s"]),
           "ratio": med(pairs), "pair_ratio_range": [min(pairs), max(pairs)],
           "ours_cpu_s": med(x for r in reps for x in r["ours_cpu_s"]),
           "plain_cpu_s": med(x for r in reps for x in r["plain_cpu_s"]),
           "cpu_ratio": med(x for r in reps for x in r["cpu_pair_ratios"]),
           "cpu_ratio_range": [min(x for r in reps for x in r["cpu_pair_ratios"]),
                               max(x for r in reps for x in r["cpu_pair_ratios"])],
           "ratios": [r["ratio"] for r in reps],
           "ours_first_s": ours_first, "plain_first_s": plain_first, "plain_start_s": plain.start_s,
           "plain_parts_s": {k: med(p[k] for r in reps for p in r["plain_parts"])
                             for k in ("setup_s", "render_s", "sync_s", "trace_s", "write_s", "read_s")},
           "check": check, "rss_mib": {"worker": worker_rss, "ours": ours_rss, "plain": plain_rss},
           "blender": blender, "gl": gl, "reps": reps}
    if args.tile:
        out["tile_s"] = med(x for r in reps for x in r["tile_s"])
        out["tile_ratio"] = med(x for r in reps for x in r["tile_pair_ratios"])
        out["tile_px"] = med(px for r in reps for px in r["tile_px"])
    return out


# --- 1b. a placed scene -----------------------------------------------------------------

def scene_payload(scene, npz: Path) -> dict:
    """The scene as the baseline builds it in bpy: ours' own ``scene`` request
    (its builder: pyrender's primitives in their materials, the room, the
    lamps), its arrays in an ``.npz``."""
    from pvnet_data.renderers.cycles_messages import scene_message

    header, arrays = scene_message(scene)
    np.savez(npz, **arrays)
    return {**header, "npz": str(npz)}


def per_scene_image(args, samples: int, tmp: Path) -> dict:
    from pvnet_data.generation.sampling import sample_rng
    from pvnet_data.generation.scene_setup import draw_camera
    from pvnet_data.generation.scenes import scene_context
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import load_spec

    W, H = parse_size(args.scene_size)
    spec = load_spec(SCENES, ["renders.renderer=cycles", f"cycles.samples={samples}", f"cycles.threads={args.threads}",
                              "scenes.count=2", f"scenes.views={args.scene_views}", *size_overrides(args.scene_size)])
    print(f"1b. a placed scene, {samples} samples, {W}x{H}: set-up", file=sys.stderr)
    ctx = scene_context(spec, RendererFactory.for_spec(spec, "osmesa", 1, workers=1))
    ours = ctx.renderer
    plain = PlainBpy(ours.settings, args.plain_output, args.plain_persistent)
    K = np.asarray(spec.camera.K, np.float64)
    try:
        setup = ctx.setup(0)
        scene = setup.scene
        views = []
        for v in range(200):
            if len(views) == args.scene_views + 1:
                break
            camera, _ = draw_camera(sample_rng(spec.seed, "scenes", v), spec.scenes, setup.targets, setup.centres,
                                    setup.placement.hulls_world)  # as SceneContext.make_sample draws a view
            if camera is not None:
                views.append((camera.R_cam_from_world, camera.t_cam_from_world))
        warm, views = views[0], views[1:]
        t0 = time.perf_counter()
        ours.render_scene(scene, *warm, K, W, H)
        ours_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        plain.ask(scene_payload(scene, tmp / "scene.npz"))
        plain_setup = time.perf_counter() - t0

        def job(R, t, dump=None):
            header, _ = ours.scene_view_request(scene, R, t, K, W, H)  # ours' own request: camera and seed
            j = {"camera": header["camera"], "seed": header["seed"]}
            if dump:
                j["dump"] = dump
            return j

        plain.ask({"op": "render", "jobs": [job(*warm)]})
        reps, check = [], None
        for rep in range(args.repeat):
            row = {"ours_s": [], "plain_s": [], "ours_cpu_s": [], "plain_cpu_s": []}
            for k, (R, t) in enumerate(views):
                first_pair = rep == 0 and k == 0
                order = ("ours", "plain") if (rep * len(views) + k) % 2 == 0 else ("plain", "ours")
                for side in order:
                    if side == "ours":
                        c0 = cpu_s() + cpu_s(ours.process.pid)
                        t0 = time.perf_counter()
                        out = ours.render_scene(scene, R, t, K, W, H)
                        row["ours_s"].append(time.perf_counter() - t0)
                        row["ours_cpu_s"].append(cpu_s() + cpu_s(ours.process.pid) - c0)
                        if first_pair:
                            first = (out.rgb.copy(), out.depth > 0)
                    else:
                        c0 = cpu_s(plain.proc.pid)
                        answer = plain.ask({"op": "render", "jobs": [job(R, t, str(tmp / "scene0.npy")
                                                                         if first_pair else None)]})
                        row["plain_cpu_s"].append(cpu_s(plain.proc.pid) - c0)
                        row["plain_s"].append(answer["images"][0]["s"])
            row["pair_ratios"] = [o / p for o, p in zip(row["ours_s"], row["plain_s"])]
            row["cpu_pair_ratios"] = [o / p for o, p in zip(row["ours_cpu_s"], row["plain_cpu_s"])]
            row["ours_median_s"] = statistics.median(row["ours_s"])
            row["plain_median_s"] = statistics.median(row["plain_s"])
            row["ratio"] = row["ours_median_s"] / row["plain_median_s"]
            if rep == 0:
                check = compare_images(*first, np.load(tmp / "scene0.npy"))
            reps.append(row)
            print(f"  repetition {rep + 1}/{args.repeat}: ours {row['ours_median_s']:.2f} s, plain "
                  f"{row['plain_median_s']:.2f} s a view, ours/plain "
                  f"{', '.join(f'{x:.3f}' for x in row['pair_ratios'])}", file=sys.stderr)
        objects = len(scene.objects)
    finally:
        ours.close()
        plain.close()
    med = statistics.median
    return {"samples": samples, "size": f"{W}x{H}", "views_per_rep": len(views), "objects": objects,
            "ours_s": med(x for r in reps for x in r["ours_s"]), "plain_s": med(x for r in reps for x in r["plain_s"]),
            "ratio": med(x for r in reps for x in r["pair_ratios"]), "ratios": [r["ratio"] for r in reps],
            "pair_ratio_range": [min(x for r in reps for x in r["pair_ratios"]),
                                 max(x for r in reps for x in r["pair_ratios"])],
            "ours_cpu_s": med(x for r in reps for x in r["ours_cpu_s"]),
            "plain_cpu_s": med(x for r in reps for x in r["plain_cpu_s"]),
            "cpu_ratio": med(x for r in reps for x in r["cpu_pair_ratios"]),
            "ours_first_s": ours_first, "plain_setup_s": plain_setup, "check": check, "reps": reps}

