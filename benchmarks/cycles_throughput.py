"""What the Cycles backend (``renders.renderer: cycles``) costs per image,
against a plain bpy loop that renders the same scene with the same Cycles
settings in the same run, what a Blender worker's memory does over a long
loop, and where one image's time goes. Run by hand (not a test):

    PVNET_DATA_BLENDER_PYTHON=/tmp/cyc/venv/bin/python .venv/bin/python benchmarks/cycles_throughput.py \\
        [--quick] [--parts 1,2,3] [--samples 16,50] [--size 640x480] [--images 4] [--repeat 3] [--no-tile]
        [--scene-views 2] [--scene-size 320x240] [--mem-images 500] [--mem-size 160x120] [--mem-samples 1]
        [--share-images 4] [--share-small 1] [--threads 2] [--plain-output png|exr] [--plain-persistent 1]
        [--scene-share-views 3] [--candidate-views 4] [--candidates NAMES] [--json FILE]

(3 to 5 minutes with the defaults on this project's 2-core machine; figures in
docs/benchmarks.md, "Cycles backend".)

Both sides render the demo object (``recipes/demo.yaml``'s, ``recipes/assets/
demo_object.obj``) at poses and lights drawn as the renders part draws them
(``sample_rng(seed, 'renders', i)``, ``sample_view``, ``sample_lighting``),
LINEMOD's K scaled to the image size, the full frame, with ``CyclesSpec``'s
defaults (light paths 8/4/4/8/8, Blackman-Harris 1.5 px, lamp radius 5 cm, no
denoiser) but ``--samples`` and ``--threads`` (2: both cores). Each image of the
baseline gets the very request that ours sends its worker for it (camera,
lamps, ambient light, seed: ``CyclesRenderer.render_request``, made by the
builders of ``renderers/cycles_messages.py``), and the same ``init``.

1. **Seconds per image.** Ours: ``CyclesRenderer.render`` (``create_renderer(
   'osmesa', 1, 'cycles', 'pbr', settings)``), which is the geometry pass in
   pyrender (depth, mask), the request to the Blender worker, its render (an
   EXR in ``/dev/shm``, read back), the answer, the sRGB conversion and the
   check of Cycles' silhouette against the mask. The baseline:
   ``benchmarks/cycles_plain_bpy.py`` in Blender's own Python, the per-image
   work that a BlenderProc user pays (the OBJ imported once; per image the
   camera, lamps, world colour and seed set in bpy,
   ``bpy.ops.render.render(write_still=True)`` to a PNG in ``/dev/shm``, read
   back with OpenImageIO); its colour only, no labels. Both processes are
   started and warmed up (one image each, not timed; its time is printed as
   the time to the first image) for each sample count; then each repetition
   renders ``--images`` poses, each by both sides back to back (who goes
   first turns from pose to pose, so that a change in the machine's load
   falls on both). Printed: the median seconds over all images, the median
   of the per-pose ratios ours/plain (and their range), and each
   repetition's ratio of medians. ``--tile`` (the default) adds ours as the
   renders part calls it (``render_object``: the square tile about the
   object, not the full frame), against the baseline's full frame.
   ``--scene-views V`` (2) adds a placed scene of ``recipes/scenes.yaml`` at
   ``--scene-size`` (``SceneContext.setup``, then V views drawn as the scenes
   part draws them), at the first ``--samples``: ours ``render_scene``
   against the baseline rendering the same scene built in bpy from the same
   arrays (set-up once, not timed), pose by pose as above. The
   first image of each side is compared (silhouette IoU, mean colour
   difference) to show that both drew the same scene.
2. **Memory.** In a fresh process of its own (as a worker), ``--mem-images``
   images of ``--mem-size`` at ``--mem-samples`` sample(s): ``VmRSS`` of the
   Blender worker (``/proc/PID/status``) and of this process after images 1,
   10, 25, 50 and every 50th; then the baseline's process through the same
   poses. The growth is a least-squares line through the readings from image
   50 on, in KiB an image.
3. **Where an image's time goes.** Ours at each ``--samples`` with an
   instrumented worker (``renderers/cycles_worker.py`` run by a wrapper this
   script writes to a temporary folder: it stamps the request's arrival, the
   start of the render, the first and last sample (Blender's
   ``render_stats`` handler), the end of the EXR write, the end of the read
   back and the answer's start, all on ``CLOCK_MONOTONIC``, as this process's
   clock) and ``geometry.render`` and ``process.call`` wrapped here. Means over
   ``--share-images`` images after a warm-up image; also (``--share-small``)
   at the memory loop's size and samples, where the fixed costs show. The
   baseline's parts (set-up, sync, path tracing, write, read back) come with
   part 1, from the same ``render_stats`` handler.

4. **A view of a placed scene** (``_cycles_scene_views.py``), at each
   ``--samples`` and ``--scene-size``: where a further view's time goes
   (``--scene-share-views``; Blender's phases from Cycles' status messages,
   the film's read-back, the answer, pyrender's labels), and candidate
   settings (light tree, tiles, compositing, persistent data between views)
   against the default, view by view in one run (``--candidate-views``,
   ``--candidates``), each film compared bit for bit with the default's.
   Not in the default ``--parts``: ``--parts 4``.

``--quick`` runs all parts at tiny sizes (a smoke test, about a minute); its
figures mean nothing.

The parts live beside this file: ``_cycles_common.py`` (the machine, the
poses, the baseline's process and its requests), ``_cycles_per_image.py``
(part 1), ``_cycles_memory_shares.py`` (parts 2 and 3); this file reports.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _cycles_common import Poses, gl_renderer, machine  # noqa: E402
from _cycles_memory_shares import PARTS, memory, memory_in_child, shares  # noqa: E402
from _cycles_per_image import per_image, per_scene_image  # noqa: E402
from _cycles_scene_views import candidates, report_scene, scene_shares  # noqa: E402


# --- the report ----------------------------------------------------------------------------------

def report(m: dict, tp: list, sc: list, mem: dict | None, sh: list, args) -> None:
    print(f"\nmachine: {m.get('cpu_model')}, nproc {m['nproc']}, {m.get('mem_total_gib')} GiB; GL {m.get('gl')}; "
          f"Blender {m.get('blender')}; commit {m['commit']}; load average {m['loadavg_start'][0]:.2f} at the start, "
          f"{m['loadavg_end'][0]:.2f} at the end; {m['elapsed_s']:.0f} s in all")
    if tp:
        print(f"\n1. seconds per image, full frame, {args.threads} threads, {args.repeat} repetitions of "
              f"{args.images} poses, each pose rendered by both back to back (who goes first turns): s = median "
              "over all images; ours/plain = median of the per-pose ratios (min-max); per repetition = the ratio "
              "of its medians")
        print(f"{'samples':>7} {'size':>9} {'ours s':>7} {'plain s':>8} {'ours/plain':>10} {'min-max':>13} "
              f"{'per repetition':>22} {'first image ours / plain s':>27}"
              + (f" {'tile s':>7} {'tile/plain':>10}" if args.tile else ""))
        for r in tp:
            lo, hi = r["pair_ratio_range"]
            print(f"{r['samples']:7d} {r['size']:>9} {r['ours_s']:7.3f} {r['plain_s']:8.3f} {r['ratio']:10.3f} "
                  f"{lo:6.3f}-{hi:<6.3f} {', '.join(f'{x:.3f}' for x in r['ratios']):>22} "
                  f"{r['ours_first_s']:13.2f} / {r['plain_first_s']:<11.2f}"
                  + (f" {r['tile_s']:7.3f} {r['tile_ratio']:10.3f}" if args.tile else ""))
        print("  CPU time (user + system, all threads; ours: this process and the worker), seconds an image:")
        for r in tp:
            lo, hi = r["cpu_ratio_range"]
            print(f"{r['samples']:7d} {r['size']:>9} {r['ours_cpu_s']:7.3f} {r['plain_cpu_s']:8.3f} "
                  f"{r['cpu_ratio']:10.3f} {lo:6.3f}-{hi:<6.3f}")
        if args.tile:
            print("  tile: ours through render_object, as the renders part calls it (a square tile about the object, "
                  f"median {statistics.median(r['tile_px'] for r in tp):.0f} px a side), against the plain full frame")
        for r in tp:
            c = r["check"]
            p = {k: 1e3 * v for k, v in r["plain_parts_s"].items()}
            print(f"  {r['samples']} samples: plain's parts (medians, ms): set-up {p['setup_s']:.1f}, "
                  f"bpy.ops.render.render {p['render_s']:.1f} (sync {p['sync_s']:.1f}, path tracing "
                  f"{p['trace_s']:.1f}, {args.plain_output.upper()} write {p['write_s']:.1f}), read back "
                  f"{p['read_s']:.1f}; "
                  + ("same image? not compared (EXR); " if c is None else
                     f"same image? silhouette IoU {c['iou']:.4f} ({c['mask_px']} px), mean colour "
                     f"{c['mean_ours']:.1f} ours, {c['mean_plain']:.1f} plain, mean |difference| "
                     f"{c['mean_abs_diff']:.2f} of 255; ")
                  + f"RSS after the run: worker "
                  f"{r['rss_mib']['worker']:.0f} MiB, ours {r['rss_mib']['ours']:.0f} MiB, plain "
                  f"{r['rss_mib']['plain']:.0f} MiB")
    for r in sc or []:
        c = r["check"]
        print(f"\n1b. a placed scene ({r['objects']} objects), {r['size']}, {r['samples']} samples, "
              f"{r['views_per_rep']} views a repetition: ours {r['ours_s']:.3f} s, plain {r['plain_s']:.3f} s a view, "
              f"ours/plain {r['ratio']:.3f} (range {r['pair_ratio_range'][0]:.3f}-{r['pair_ratio_range'][1]:.3f}; "
              f"per repetition {', '.join(f'{x:.3f}' for x in r['ratios'])}); CPU s a view ours "
              f"{r['ours_cpu_s']:.3f}, plain {r['plain_cpu_s']:.3f}, ours/plain {r['cpu_ratio']:.3f}; "
              + ("" if c is None else f"first images: mean colour {c['mean_ours']:.1f} ours, {c['mean_plain']:.1f} "
                                      f"plain, mean |difference| {c['mean_abs_diff']:.2f} of 255; ")
              + f"first image ours {r['ours_first_s']:.2f} s (with the scene's "
              f"upload), the plain loop's scene set-up {r['plain_setup_s']:.2f} s")
    if mem:
        print(f"\n2. memory: {mem['images']} images of {mem['size']} at {mem['samples']} sample(s) "
              f"(ours {mem['ours_s_per_image']:.3f} s, plain {mem['plain_s_per_image']:.3f} s an image)")
        print(f"{'after image':>11} {'worker MiB':>11} {'ours MiB':>9} {'plain MiB':>10}")
        for r in mem["rows"]:
            print(f"{r['image']:11d} {r['worker_mib']:11.1f} {r['ours_mib']:9.1f} {r['plain_mib']:10.1f}")
        k = mem["kib_per_image"]
        print(f"  growth from image {mem['growth_from']} on (least squares): worker {k['worker']:+.1f}, ours "
              f"{k['ours']:+.1f}, plain {k['plain']:+.1f} KiB an image")
    for r in sh or []:
        print(f"\n3. where an image's time goes: {r['size']}, {r['samples']} samples, mean of {r['images']} images, "
              f"{r['mean_s']['total']:.3f} s an image")
        for k, label in PARTS:
            print(f"  {label:<56} {1e3 * r['mean_s'][k]:9.1f} ms {100 * r['share'][k]:6.1f} %")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="all parts at tiny sizes (a smoke test)")
    ap.add_argument("--parts", default="1,2,3", help="which parts to run, e.g. 1,3 (4: a scene's views)")
    ap.add_argument("--samples", default="16,50", help="1, 3: sample counts, comma-separated")
    ap.add_argument("--size", default="640x480", help="1, 3: image size WxH (K scaled from LINEMOD's 640x480)")
    ap.add_argument("--images", type=int, default=4, help="1: images per side and repetition")
    ap.add_argument("--repeat", type=int, default=3, help="1: repetitions (alternating order), medians printed")
    ap.add_argument("--tile", action=argparse.BooleanOptionalAction, default=True,
                    help="1: also ours through render_object (the renders part's tile)")
    ap.add_argument("--scene-views", type=int, default=2,
                    help="1: views of a placed scene (recipes/scenes.yaml) per repetition, at the first --samples "
                         "(0: none)")
    ap.add_argument("--scene-size", default="320x240", help="1: the placed scene's image size")
    ap.add_argument("--threads", type=int, default=2, help="Cycles threads, both sides")
    ap.add_argument("--plain-output", default="png", choices=("png", "exr"),
                    help="the baseline's file: 8-bit RGBA PNG, or a float EXR with colour, object index and depth")
    ap.add_argument("--plain-persistent", type=int, default=1, choices=(0, 1),
                    help="the baseline's render.use_persistent_data (1: as bproc.renderer and ours set it)")
    ap.add_argument("--mem-images", type=int, default=500, help="2: images in the memory loop")
    ap.add_argument("--mem-size", default="160x120", help="2: image size")
    ap.add_argument("--mem-samples", type=int, default=1, help="2: samples")
    ap.add_argument("--share-images", type=int, default=4, help="3: images timed per sample count")
    ap.add_argument("--share-small", type=int, default=1, choices=(0, 1),
                    help="3: also at --mem-size and --mem-samples (the fixed costs of an image)")
    ap.add_argument("--scene-share-views", type=int, default=3,
                    help="4: further views of a scene timed per sample count (4a, at --scene-size)")
    ap.add_argument("--candidate-views", type=int, default=4, help="4: views per candidate setting (4b)")
    ap.add_argument("--candidates", default="",
                    help="4: only the candidates whose names contain one of these (comma-separated)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--mem-child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.quick:
        args.size, args.images, args.repeat, args.samples = "160x120", 2, 2, "2,4"
        args.mem_images, args.mem_size, args.share_images = min(args.mem_images, 30), "64x48", 2
        args.scene_views, args.scene_size = min(args.scene_views, 2), "160x120"
        args.scene_share_views, args.candidate_views = min(args.scene_share_views, 1), min(args.candidate_views, 1)
    if args.mem_child is not None:  # part 2 in a fresh process, as a worker
        args.mem_child.write_text(json.dumps(memory(args)))
        return
    parts = {int(p) for p in args.parts.split(",") if p.strip()}
    samples = [int(s) for s in args.samples.split(",") if s.strip()]
    m = machine()
    t_start = time.perf_counter()
    tp, sc, mem, sh, ssh, cands = [], [], None, [], [], []
    poses = Poses(args.size)
    with tempfile.TemporaryDirectory(prefix="cycles-bench-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None) \
            as tmp:
        if 1 in parts:
            for s in samples:
                tp.append(per_image(args, poses, s, Path(tmp)))
            if args.scene_views:
                sc.append(per_scene_image(args, samples[0], Path(tmp)))
        if 3 in parts:
            for s in samples:
                sh.append(shares(args, poses, s, Path(tmp)))
            if args.share_small:  # the fixed costs, at the memory loop's size and samples
                sh.append(shares(args, Poses(args.mem_size), args.mem_samples, Path(tmp)))
        if 4 in parts:
            chosen = [c.strip() for c in args.candidates.split(",") if c.strip()]
            for s in samples:
                ssh.append(scene_shares(args, s, Path(tmp)))
                cands.append(candidates(args, s, Path(tmp), chosen))
    if 2 in parts:
        mem = memory_in_child(args)
    m["gl"] = next((r["gl"] for r in tp if r.get("gl")), None) or gl_renderer()
    m["blender"] = next((r["blender"] for r in tp), None)
    m["loadavg_end"] = os.getloadavg()
    m["elapsed_s"] = time.perf_counter() - t_start
    report(m, tp, sc, mem, sh, args)
    report_scene(ssh, cands)
    print("\n(command: PVNET_DATA_BLENDER_PYTHON=... python benchmarks/cycles_throughput.py "
          + " ".join(sys.argv[1:]) + ")")
    if args.json:
        args.json.write_text(json.dumps({"machine": m, "per_image": tp, "scene": sc, "memory": mem, "shares": sh,
                                         "scene_shares": ssh, "candidates": cands, "argv": sys.argv[1:]},
                                        indent=1, default=str))


if __name__ == "__main__":
    main()
