"""Part 4 of ``benchmarks/cycles_throughput.py``: a view of a placed scene by
Cycles (``recipes/scenes.yaml`` with ``renders.renderer=cycles``), where its
time goes and what candidate settings would save.

4a. **Where a view's time goes.** ``CyclesRenderer.render_scene`` on further
views of one scene (the scene sent and its first view drawn before, not
timed), with an instrumented worker (:data:`WRAPPER`): Blender's own phases
from Cycles' status messages (Blender's ``render_stats`` handler, each message
a phase until the next: Blender before Cycles' first message, Cycles'
synchronisation of Blender's objects, BVH and mesh updates, its other
updates, path tracing from ``Sample 0`` to ``Finished``, the EXR write), the
EXR read back, the answer over the pipe, pyrender's label pass
(``render_scene_labels``) and our side (uncrop, sRGB, silhouette checks).

4b. **Candidate settings.** Two Blender workers (``BlenderProcess``, the
instrumented worker) hold the same scene: the current default and one
candidate; each view goes to both back to back (who goes first turns), and
the ratio candidate / default of the worker's time from request to answer
(wall and CPU time) is taken per view (median, range), and the medians of
what is not path tracing (``fixed``: Blender's set-up, Cycles' sync, BVH and
updates, the film's read-back), which a setting of the scene's build changes. Each answer's film (float32 colour and object
index, before any conversion) is compared with the default's bit for bit:
``same`` means every value equal on every view. Candidates (:data:`CANDIDATES`):
Cycles' light tree on, automatic tiling off, 256-pixel tiles, compositing and
sequencer off, Cycles' scene built afresh for every view (persistent data
off between views, which the worker keeps on), and the view layer's
collections and the world's colour set again for every view (as the worker
did before: it made Cycles rebuild the BVH of the scene it keeps)."""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from _cycles_common import REPO, SCENES, cpu_s, parse_size, size_overrides

__all__ = ["CANDIDATES", "SCENE_PARTS", "WRAPPER", "candidates", "scene_shares"]

WRAPPER = r'''
"""The Blender worker with time stamps and a variant of its settings (benchmarks/_cycles_scene_views.py)."""
import json, sys, time
sys.path.insert(0, {renderers!r})
import numpy as np
import cycles_bpy as B
import cycles_worker as W

VARIANT = json.loads({variant!r})
marks, phases = {{}}, []


def _stats(*args):
    text = next((a for a in args if isinstance(a, str)), "")
    now = time.monotonic()
    if "| Sample " in text and "pt_start" not in marks:
        marks["pt_start"] = now
    if "| Finished" in text:
        marks["pt_end"] = now
    if "pt_start" not in marks:
        phases.append((now, text.split("| ", 1)[-1]))


def _complete(*args):
    marks["complete"] = time.monotonic()


_init = W.Worker.__init__


def __init__(self):
    _init(self)  # after read_factory_settings, which clears the handlers
    self.bpy.app.handlers.render_stats.append(_stats)
    self.bpy.app.handlers.render_complete.append(_complete)


W.Worker.__init__ = __init__
_configure = B.configure_cycles


def configure(bpy, scene, settings, exr):
    _configure(bpy, scene, settings, exr)
    c = scene.cycles
    if "light_tree" in VARIANT:
        c.use_light_tree = VARIANT["light_tree"]
    if "auto_tile" in VARIANT:
        c.use_auto_tile = VARIANT["auto_tile"]
    if "tile_size" in VARIANT:
        c.tile_size = VARIANT["tile_size"]
    if "compositing" in VARIANT:
        scene.render.use_compositing = scene.render.use_sequencer = VARIANT["compositing"]


B.configure_cycles = configure
_render_scene = W.Worker.render_scene


def render_scene(self, h, a):
    if VARIANT.get("eager"):  # the view layer and the world set again for every view, as before 2026-12-22
        self.shown, self.worlds.ambient = None, None
    return _render_scene(self, h, a)


W.Worker.render_scene = render_scene
_render = W.Film.render


def _timed_render(self, seed, keep=None):
    if VARIANT.get("persistent") is False:
        keep = None  # Cycles' scene built afresh for every view
    marks["op_start"] = time.monotonic()
    out = _render(self, seed, keep)
    marks["read_end"] = time.monotonic()
    return out


W.Film.render = _timed_render
_read, _write = W.read_message, W.write_message


def read_message(stream):
    out = _read(stream)
    marks.clear()
    phases.clear()
    marks["request"] = time.monotonic()
    return out


def write_message(stream, header, arrays=None):
    if arrays and "rgba" in arrays and "op_start" in marks:
        marks["reply"] = time.monotonic()
        keys = ("request", "op_start", "pt_start", "pt_end", "complete", "read_end", "reply")
        arrays = dict(arrays, bench_timing=np.array([marks.get(k, float("nan")) for k in keys], np.float64),
                      bench_phases=np.frombuffer(json.dumps(phases).encode(), np.uint8))
    return _write(stream, header, arrays)


W.read_message, W.write_message = read_message, write_message
sys.exit(W.main())
'''

#: (name, the settings it changes) against the default (``{}``).
CANDIDATES = (("light tree on", {"light_tree": True}),
              ("auto tile off", {"auto_tile": False}),
              ("tiles of 256 px", {"tile_size": 256}),
              ("compositing, sequencer off", {"compositing": False}),
              ("afresh every view (persistent off)", {"persistent": False}),
              ("view layer and world set every view", {"eager": True}))

SCENE_PARTS = (("labels", "labels: pyrender's segmentation pass (depth, ids)"),
               ("request", "request to the worker (JSON header, pipe)"),
               ("camera", "Blender set-up (world, camera) and the worker's own"),
               ("blender", "Blender before Cycles' first message (depsgraph, render init)"),
               ("sync", "Cycles: synchronising Blender's objects"),
               ("bvh", "Cycles: BVH and mesh updates"),
               ("updates", "Cycles: other updates (shaders, lights, film, kernels)"),
               ("trace", "Cycles: path tracing (Sample 0 to Finished)"),
               ("exr_write", "film read-back: EXR write (Blender)"),
               ("exr_read", "film read-back: EXR read and crop (OpenImageIO)"),
               ("answer", "answer (.npy encode, pipe, decode)"),
               ("convert", "our side: uncrop, sRGB, silhouette checks"))


def _wrapper(tmp: Path, name: str, variant: dict) -> Path:
    path = tmp / f"scene_worker_{name}.py"
    path.write_text(WRAPPER.format(renderers=str(REPO / "renderers"), variant=json.dumps(variant)))
    return path


def _phase_key(text: str) -> str:
    if text.startswith("Synchronizing"):
        return "sync"
    if "BVH" in text or text.startswith("Updating Mesh"):
        return "bvh"
    return "updates"


def _worker_parts(timing: np.ndarray, phases: np.ndarray) -> dict:
    """The worker's parts of one answer (seconds), from its stamps and its status messages."""
    request, op_start, pt_start, pt_end, complete, read_end, reply = timing.tolist()
    out = {"camera": (op_start - request) + (reply - read_end), "trace": pt_end - pt_start,
           "exr_write": complete - pt_end, "exr_read": read_end - complete, "worker": reply - request,
           "sync": 0.0, "bvh": 0.0, "updates": 0.0}
    marks = json.loads(bytes(phases).decode())
    out["blender"] = (marks[0][0] if marks else pt_start) - op_start
    for (t, text), nxt in zip(marks, [m[0] for m in marks[1:]] + [pt_start]):
        out[_phase_key(text)] += nxt - t
    return out


def _scene_and_views(args, samples: int, size: str, n_views: int):
    """The spec, its first scene (a SceneContext on pyrender's OSMesa) and ``n_views`` + 1 views of it
    drawn as the scenes part draws them (the first to warm up)."""
    from pvnet_data.generation.sampling import sample_rng
    from pvnet_data.generation.scene_setup import draw_camera
    from pvnet_data.generation.scenes import scene_context
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import load_spec

    spec = load_spec(SCENES, ["renders.renderer=cycles", f"cycles.samples={samples}", f"cycles.threads={args.threads}",
                              "scenes.count=1", f"scenes.views={n_views + 1}", *size_overrides(size)])
    ctx = scene_context(spec, RendererFactory.for_spec(spec, "osmesa", 1, workers=1))
    setup = ctx.setup(0)
    views = []
    for v in range(200):
        if len(views) == n_views + 1:
            break
        camera, _ = draw_camera(sample_rng(spec.seed, "scenes", v), spec.scenes, setup.targets, setup.centres,
                                setup.placement.hulls_world)  # as SceneContext.make_sample draws a view
        if camera is not None:
            views.append((camera.R_cam_from_world, camera.t_cam_from_world))
    return spec, ctx, setup.scene, views


def scene_shares(args, samples: int, tmp: Path) -> dict:
    """4a: the parts of further views of one scene (means over ``args.scene_share_views``)."""
    W, H = parse_size(args.scene_size)
    spec, ctx, scene, views = _scene_and_views(args, samples, args.scene_size, args.scene_share_views)
    ours = ctx.renderer
    K = np.asarray(spec.camera.K, np.float64)
    ours.process.script = _wrapper(tmp, "default", {})
    labels_of, call = ours.geometry.render_scene_labels, ours.process.call
    stamps = {}

    def timed_labels(*a, **k):
        t0 = time.monotonic()
        try:
            return labels_of(*a, **k)
        finally:
            stamps["labels"] = time.monotonic() - t0

    def timed_call(header, arrays=None):
        t0 = time.monotonic()
        head, out = call(header, arrays)
        stamps["call"] = (t0, time.monotonic(), out.pop("bench_timing", None), out.pop("bench_phases", None))
        return head, out

    ours.geometry.render_scene_labels, ours.process.call = timed_labels, timed_call
    print(f"4a. a scene's views: {samples} samples, {W}x{H}", file=sys.stderr)
    rows = []
    try:
        t0 = time.monotonic()
        ours.render_scene(scene, *views[0], K, W, H)  # the scene sent, its first view: not timed
        first_s = time.monotonic() - t0
        for R, t in views[1:]:
            stamps.clear()
            t0 = time.monotonic()
            ours.render_scene(scene, R, t, K, W, H)
            total = time.monotonic() - t0
            c0, c1, timing, phases = stamps["call"]
            row = {"total": total, "labels": stamps["labels"], **_worker_parts(timing, phases)}
            row["request"] = timing[0] - c0
            row["answer"] = c1 - timing[-1]
            row["convert"] = total - sum(row[k] for k, _ in SCENE_PARTS if k != "convert")
            rows.append(row)
    finally:
        ours.close()
    mean = {k: statistics.mean(r[k] for r in rows) for k in ("total", *(k for k, _ in SCENE_PARTS))}
    return {"samples": samples, "size": f"{W}x{H}", "views": len(rows), "objects": len(scene.objects),
            "first_view_s": first_s, "mean_s": mean, "share": {k: mean[k] / mean["total"] for k, _ in SCENE_PARTS},
            "rows": rows}


def _same(a: dict, b: dict) -> int:
    """Film values (colour, object index, box) that differ between two answers; 0: bit for bit equal."""
    if not np.array_equal(a["box"], b["box"]):
        return -1
    return int(np.count_nonzero(a["rgba"] != b["rgba"]) + np.count_nonzero(a["index"] != b["index"]))


def candidates(args, samples: int, tmp: Path, chosen=None) -> dict:
    """4b: each candidate against the default, view by view, in one run (module docstring)."""
    from pvnet_data.renderers.cycles_messages import scene_message
    from pvnet_data.renderers.cycles_renderer import BlenderProcess

    W, H = parse_size(args.scene_size)
    todo = [(name, variant) for name, variant in CANDIDATES if not chosen or any(c in name for c in chosen)]
    out = {"samples": samples, "size": f"{W}x{H}", "views": args.candidate_views, "candidates": []}
    if not todo or args.candidate_views < 1:
        return out
    spec, ctx, scene, views = _scene_and_views(args, samples, args.scene_size, args.candidate_views)
    K = np.asarray(spec.camera.K, np.float64)
    requests = [ctx.renderer.scene_view_request(scene, R, t, K, W, H) for R, t in views]
    ctx.renderer.close()
    base = BlenderProcess(ctx.renderer.settings, _wrapper(tmp, "default", {}))
    try:
        base.call(*scene_message(scene))
        base.call(*requests[0])  # the first view: not timed
        for name, variant in todo:
            print(f"4b. {samples} samples, {W}x{H}: {name}", file=sys.stderr)
            other = BlenderProcess(ctx.renderer.settings, _wrapper(tmp, f"c{len(out['candidates'])}", variant))
            ratios, cpu_ratios, base_s, cand_s, differ, fixed = [], [], [], [], [], {"base": [], "other": []}
            try:
                other.call(*scene_message(scene))
                other.call(*requests[0])
                for k, request in enumerate(requests[1:]):
                    got = {}
                    for side in (("base", "other") if k % 2 == 0 else ("other", "base")):
                        proc = base if side == "base" else other
                        c0 = cpu_s(proc.pid)
                        answer = proc.call(*request)[1]
                        got[side] = (answer, _worker_parts(answer.pop("bench_timing"), answer.pop("bench_phases")),
                                     cpu_s(proc.pid) - c0)
                    base_s.append(got["base"][1]["worker"])
                    cand_s.append(got["other"][1]["worker"])
                    ratios.append(cand_s[-1] / base_s[-1])
                    cpu_ratios.append(got["other"][2] / got["base"][2])
                    for side in fixed:  # what is not path tracing: sync, BVH, updates, read-back
                        fixed[side].append(got[side][1]["worker"] - got[side][1]["trace"])
                    differ.append(_same(got["base"][0], got["other"][0]))
            finally:
                other.close()
            out["candidates"].append({"name": name, "variant": variant, "ratio": statistics.median(ratios),
                                      "range": [min(ratios), max(ratios)], "ratios": ratios,
                                      "cpu_ratio": statistics.median(cpu_ratios), "cpu_ratios": cpu_ratios,
                                      "cpu_range": [min(cpu_ratios), max(cpu_ratios)],
                                      "default_fixed_s": statistics.median(fixed["base"]),
                                      "candidate_fixed_s": statistics.median(fixed["other"]),
                                      "default_s": statistics.median(base_s), "candidate_s": statistics.median(cand_s),
                                      "differing_values": differ, "same": all(d == 0 for d in differ)})
            c = out["candidates"][-1]
            print(f"  ratio {c['ratio']:.3f} ({c['range'][0]:.3f}-{c['range'][1]:.3f}), CPU time {c['cpu_ratio']:.3f} "
                  f"({c['cpu_range'][0]:.3f}-{c['cpu_range'][1]:.3f}), same film: {c['same']} "
                  f"{differ}", file=sys.stderr)
    finally:
        base.close()
    return out


def report_scene(sh: list, cands: list) -> None:
    """Print parts 4a and 4b."""
    for r in sh:
        print(f"\n4a. a scene's further view ({r['objects']} objects): {r['size']}, {r['samples']} samples, mean of "
              f"{r['views']} views, {r['mean_s']['total']:.3f} s a view (its first view, with the scene's upload, "
              f"{r['first_view_s']:.2f} s)")
        for k, label in SCENE_PARTS:
            print(f"  {label:<62} {1e3 * r['mean_s'][k]:9.1f} ms {100 * r['share'][k]:6.1f} %")
    for r in (r for r in cands if r["candidates"]):
        print(f"\n4b. candidates against the default, {r['size']}, {r['samples']} samples, {r['views']} views each "
              "(candidate / default per view, alternating: the worker's wall time from request to answer, and its "
              "CPU time, all threads; medians, min-max)")
        print(f"  {'candidate':<38} {'wall':>6} {'min-max':>13} {'CPU':>6} {'min-max':>13} {'default s':>9} "
              f"{'cand. s':>8} {'fixed ms':>15}  same film?")
        for c in r["candidates"]:
            print(f"  {c['name']:<38} {c['ratio']:6.3f} {c['range'][0]:6.3f}-{c['range'][1]:<6.3f} "
                  f"{c['cpu_ratio']:6.3f} {c['cpu_range'][0]:6.3f}-{c['cpu_range'][1]:<6.3f} "
                  f"{c['default_s']:9.3f} {c['candidate_s']:8.3f} "
                  f"{1e3 * c['default_fixed_s']:7.1f}/{1e3 * c['candidate_fixed_s']:<7.1f}  "
                  + ("yes, bit for bit" if c["same"] else f"no: {c['differing_values']} values differ"))
