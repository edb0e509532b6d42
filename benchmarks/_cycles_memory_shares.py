"""Parts 2 and 3 of ``benchmarks/cycles_throughput.py``: a Blender worker's
memory over a long loop (in a fresh process), and where one image's time
goes (an instrumented worker)."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _cycles_common import (DEMO_OBJ, OBJ_ID, REPO, WARM_INDEX, PlainBpy, Poses, cycles_settings, material_of,
                            new_ours, plain_job, rss_mib)

THROUGHPUT = Path(__file__).resolve().with_name("cycles_throughput.py")


# --- 2. memory ---------------------------------------------------------------------------

def _slope_kib(rows: list, key: str, start: int) -> float:
    pts = [(r["image"], r[key]) for r in rows if r["image"] >= start]
    if len(pts) < 2:
        return float("nan")
    x, y = np.array(pts, np.float64).T
    return float(np.polyfit(x, y, 1)[0] * 1024.0)


def memory(args) -> dict:
    """In a fresh process: ours, then the baseline, through the same poses."""
    poses = Poses(args.mem_size)
    settings = cycles_settings(args, args.mem_samples)
    N = args.mem_images
    marks = sorted({m for m in (1, 10, 25, *range(50, N + 1, 50), N) if m <= N})
    ours = new_ours(settings)
    ours.add_object(OBJ_ID, poses.model.mesh)
    rows = []
    print(f"2. memory: ours, {N} images of {args.mem_size} at {args.mem_samples} sample(s)", file=sys.stderr)
    for i in range(N):
        R, t, lighting = poses.draw(i)
        ours.render(OBJ_ID, R, t, poses.K, poses.width, poses.height, lighting)
        if i == 0:
            t_start = time.perf_counter()  # the first image starts the worker: the rate is of the others
        if i + 1 in marks:
            rows.append({"image": i + 1, "worker_mib": rss_mib(ours.process.pid), "ours_mib": rss_mib(),
                         "elapsed_s": time.perf_counter() - t_start})
    ours_s = time.perf_counter() - t_start
    jobs = [plain_job(ours, poses, *poses.draw(i)) for i in range(N)]
    material = material_of(poses.model.mesh)
    ours.close()
    print(f"2. memory: the plain bpy loop, {N} images", file=sys.stderr)
    plain = PlainBpy(settings, args.plain_output, args.plain_persistent)
    plain.ask({"op": "object", "path": str(DEMO_OBJ), **material})
    prows, last = [], 0
    try:
        for m in marks:
            answer = plain.ask({"op": "render", "jobs": jobs[last:m]})
            if last == 0:
                t_start = time.perf_counter()
            last = m
            prows.append({"image": m, "plain_mib": answer["rss_mib"], "elapsed_s": time.perf_counter() - t_start})
    finally:
        plain.close()
    plain_s = time.perf_counter() - t_start
    for r, p in zip(rows, prows):
        r["plain_mib"] = p["plain_mib"]
    start = 50 if N >= 100 else 1
    return {"images": N, "size": args.mem_size, "samples": args.mem_samples, "rows": rows,
            "ours_s_per_image": ours_s / max(N - 1, 1), "plain_s_per_image": plain_s / max(N - 1, 1),
            "growth_from": start,
            "kib_per_image": {k: _slope_kib(rows, f"{k}_mib", start) for k in ("worker", "ours", "plain")}}


def memory_in_child(args) -> dict:
    with tempfile.TemporaryDirectory(prefix="cycles-bench-mem-") as tmp:
        out = Path(tmp) / "memory.json"
        argv = [sys.executable, str(THROUGHPUT), "--mem-child", str(out),
                "--mem-images", str(args.mem_images), "--mem-size", args.mem_size,
                "--mem-samples", str(args.mem_samples), "--threads", str(args.threads),
                "--plain-output", args.plain_output, "--plain-persistent", str(args.plain_persistent)]
        subprocess.run(argv, check=True)
        return json.loads(out.read_text())


# --- 3. where an image's time goes -------------------------------------------------------------

WRAPPER = r'''
"""The Blender worker with time stamps (benchmarks/cycles_throughput.py, part 3)."""
import os, sys, time
sys.path.insert(0, {renderers!r})
import numpy as np
import cycles_worker as W

marks = {{}}


def _stats(*args):
    text = next((a for a in args if isinstance(a, str)), "")
    if "| Sample " in text and "pt_start" not in marks:
        marks["pt_start"] = time.monotonic()
    if "| Finished" in text:
        marks["pt_end"] = time.monotonic()


def _complete(*args):
    marks["complete"] = time.monotonic()


_init = W.Worker.__init__


def __init__(self):
    _init(self)  # after read_factory_settings, which clears the handlers
    self.bpy.app.handlers.render_stats.append(_stats)
    self.bpy.app.handlers.render_complete.append(_complete)


W.Worker.__init__ = __init__
_render = W.Film.render


def _timed_render(self, seed, keep=None):
    marks["op_start"] = time.monotonic()
    out = _render(self, seed, keep)
    marks["read_end"] = time.monotonic()
    return out


W.Film.render = _timed_render
_read, _write = W.read_message, W.write_message


def read_message(stream):
    out = _read(stream)
    marks.clear()
    marks["request"] = time.monotonic()
    return out


def write_message(stream, header, arrays=None):
    if arrays and "rgba" in arrays and "op_start" in marks:
        marks["reply"] = time.monotonic()
        keys = ("request", "op_start", "pt_start", "pt_end", "complete", "read_end", "reply")
        arrays = dict(arrays, bench_timing=np.array([marks.get(k, float("nan")) for k in keys], np.float64))
    return _write(stream, header, arrays)


W.read_message, W.write_message = read_message, write_message
sys.exit(W.main())
'''


PARTS = (("labels", "labels: pyrender's geometry pass (depth, mask)"),
         ("request", "request to the worker (JSON header, pipe)"),
         ("bpy_setup", "Blender set-up (lamps, world, material, camera)"),
         ("sync", "Cycles scene sync before the first sample"),
         ("trace", "path tracing (first to last sample)"),
         ("exr_write", "EXR write"),
         ("exr_read", "EXR read back (OpenImageIO)"),
         ("answer", "answer (.npy encode, pipe, decode)"),
         ("convert", "our side: sRGB conversion, silhouette check, the rest"))


def shares(args, poses: Poses, samples: int, tmp: Path) -> dict:
    wrapper = tmp / "timed_worker.py"
    wrapper.write_text(WRAPPER.format(renderers=str(REPO / "renderers")))
    settings = cycles_settings(args, samples)
    ours = new_ours(settings)
    ours.process.script = wrapper  # the worker with time stamps, started at the first colour render
    ours.add_object(OBJ_ID, poses.model.mesh)
    geometry_render, call = ours.geometry.render, ours.process.call
    stamps = {}

    def timed_geometry(*a, **k):
        t0 = time.monotonic()
        try:
            return geometry_render(*a, **k)
        finally:
            stamps["labels"] = time.monotonic() - t0

    def timed_call(header, arrays=None):
        t0 = time.monotonic()
        head, out = call(header, arrays)
        stamps["call"] = (t0, time.monotonic(), out.pop("bench_timing", None))
        return head, out

    ours.geometry.render, ours.process.call = timed_geometry, timed_call
    print(f"3. where the time goes: {samples} samples, {poses.width}x{poses.height}", file=sys.stderr)
    R, t, lighting = poses.draw(WARM_INDEX)
    ours.render(OBJ_ID, R, t, poses.K, poses.width, poses.height, lighting)  # warm-up
    rows = []
    for i in range(args.share_images):
        R, t, lighting = poses.draw(i)
        stamps.clear()
        t0 = time.monotonic()
        ours.render(OBJ_ID, R, t, poses.K, poses.width, poses.height, lighting)
        total = time.monotonic() - t0
        c0, c3, w = stamps["call"]
        request, op_start, pt_start, pt_end, complete, read_end, reply = w.tolist()
        row = {"total": total, "labels": stamps["labels"], "request": request - c0,
               "bpy_setup": (op_start - request) + (reply - read_end), "sync": pt_start - op_start,
               "trace": pt_end - pt_start, "exr_write": complete - pt_end, "exr_read": read_end - complete,
               "answer": c3 - reply}
        row["convert"] = total - sum(row[k] for k, _ in PARTS if k != "convert")
        rows.append(row)
    ours.close()
    mean = {k: statistics.mean(r[k] for r in rows) for k in ("total", *(k for k, _ in PARTS))}
    return {"samples": samples, "size": f"{poses.width}x{poses.height}", "images": len(rows), "mean_s": mean,
            "share": {k: mean[k] / mean["total"] for k, _ in PARTS}, "rows": rows}

