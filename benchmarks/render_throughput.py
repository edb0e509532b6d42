"""Renders per second: the pvnet-data pipeline, end to end into shards, against a
plain single-process pyrender loop measured in the same run on the same mesh.

    .venv/bin/python benchmarks/render_throughput.py [--count 600] [--workers 2] [--gl osmesa]
        [--repeat 3] [--startup-count 400] [--composites 300]

Rows (all at the spec's size, 640x480 by default, on the demo object's 12,096
triangles, two point lights):

* plain loop      one pyrender OffscreenRenderer, set the camera pose, render
                  colour and depth, write a jpg and a 16-bit png per view:
                  what a user writes by hand (the baseline, 1.0x).
* depth alone     the same loop rendering depth only and writing nothing:
                  the floor that rasterizing this mesh sets.
* pipeline        ``render_dataset`` with ``--workers`` workers: sampling,
                  lighting, backgrounds, annotations, HDF5 shards, manifest.
                  Timed end to end (worker start-up included) and in steady
                  state (from the first finished sample).
* pipeline, phong the same with ``renders.shading=phong`` (the lighter shader).
* start-up        the pipeline on ``--startup-count`` images: end to end, and
                  the time from launching its process to the first finished
                  image (interpreter, imports, models, workers, OpenGL).
* composites, truncation (``--composites N``): the rows of
                  ``composite_throughput.py`` (renders as the reference,
                  composites with every blending mode at random, fresh and
                  from an instance pool, truncation),
                  so that one command gives the speed issue's whole table
                  (docs/benchmarks.md, "Render throughput").

Every row is measured ``--repeat`` times, in turn (plain, depth, pipeline, ...
then again), each ratio against the baseline of the same repetition, and the
median of each figure over the repetitions is printed.

Each row runs in its own process, so that every one of them picks its OpenGL
platform afresh. Figures go to stdout as a table and, with --json, to a file.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

PLAIN = r'''
import os, sys, time, json
os.environ["PYOPENGL_PLATFORM"] = sys.argv[1]
os.environ.setdefault("LP_NUM_THREADS", "1") if sys.argv[5] == "1" else None
import numpy as np, cv2, trimesh, pyrender
gl, count, out, mode = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
spec = json.loads(sys.argv[6])
W, H, K = spec["width"], spec["height"], np.array(spec["K"])
poses = np.load(sys.argv[7])
t_start = time.perf_counter()
mesh = trimesh.load(spec["mesh"], force="mesh")
renderer = pyrender.OffscreenRenderer(W, H)
scene = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[0.3, 0.3, 0.3])
scene.add(pyrender.Mesh.from_trimesh(mesh))
camera = scene.add(pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], znear=0.05, zfar=5.0))
for i in range(2):
    scene.add(pyrender.PointLight(intensity=8.0), pose=np.eye(4), parent_node=camera)
flags = pyrender.RenderFlags.DEPTH_ONLY if mode == "depth" else pyrender.RenderFlags.NONE
t_first = None
for i in range(count):
    scene.set_pose(camera, poses[i % len(poses)])
    result = renderer.render(scene, flags)
    if mode == "plain":
        color, depth = result
        cv2.imwrite(f"{out}/{i:06d}.jpg", color[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        cv2.imwrite(f"{out}/{i:06d}_depth.png", np.clip(depth * 1000.0, 0, 65535).astype(np.uint16))
    if t_first is None:
        t_first = time.perf_counter()
t_end = time.perf_counter()
print(json.dumps({"total_s": t_end - t_start, "steady_s": t_end - t_first, "steady_n": count - 1}))
'''

PIPELINE = r'''
import sys, time, json
T_START = time.perf_counter()
sys.path.insert(0, sys.argv[1])
from pvnet_data.generation.workers import start_worker_server
start_worker_server(("pvnet_data.renderers",))  # as pvnet-data does first thing: the workers' imports overlap these
from pvnet_data.spec import load_spec
from pvnet_data import render_dataset
from pvnet_data.generation import jobs as engine
from pvnet_data.renderers import RendererFactory
spec = load_spec(sys.argv[2], json.loads(sys.argv[3]))
workers, gl = int(sys.argv[4]), sys.argv[5]
first = {}
import tqdm as _tqdm
class Bar(_tqdm.tqdm):
    def update(self, n=1):
        if "t" not in first:
            first["t"] = time.perf_counter()
        return super().update(n)
engine.progress_bar = Bar  # the job engine's progress bar: its first update is the first image
t0 = time.perf_counter()
render_dataset(spec, RendererFactory.for_spec(spec, gl, 1), workers=workers, progress=True)
t1 = time.perf_counter()
n = spec.renders.count * len(spec.objects)
print(json.dumps({"total_s": t1 - t0, "steady_s": t1 - first["t"], "steady_n": n - 1,
                  "first_epoch": time.time() - (t1 - first["t"]), "import_s": t0 - T_START}))
'''


def poses_file(path: Path, count: int) -> Path:
    """Object-to-camera poses as pyrender camera poses, drawn like the demo recipe's views."""
    import numpy as np

    from pvnet_data.geometry import camera_pose_gl_in_obj
    from pvnet_data.assets.models import load_model
    from pvnet_data.spec import load_spec
    from pvnet_data.generation.sampling import sample_view

    spec = load_spec(REPO / "recipes" / "demo.yaml")
    model = load_model(spec.resolve(spec.objects[0].mesh), "m")
    rng = np.random.default_rng(0)
    K = np.asarray(spec.camera.K)
    views = [sample_view(rng, spec.renders.viewpoints, model.info.center_3d, K) for _ in range(count)]
    np.save(path, np.array([camera_pose_gl_in_obj(v.R_cam_from_obj, v.t_cam_from_obj) for v in views]))
    return path


def run(cmd: list[str], env=None) -> dict:
    launched = time.time()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if r.returncode != 0:
        raise SystemExit(f"benchmark step failed:\n{r.stderr[-3000:]}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out["wall_s"] = time.time() - launched
    if "first_epoch" in out:
        out["first_s"] = out["first_epoch"] - launched  # launch to first finished image
    return out


def median(values):
    return float(statistics.median(values))


def render_rows(args, cam, poses, tmp: Path, gl: str, rep: int) -> dict:
    """One repetition of the render rows on ``gl``: raw timings per row."""
    rows = {}
    for mode, threads in (("plain", "0"), ("depth", "0")):
        out = tmp / f"{gl}-{mode}-{rep}"
        out.mkdir()
        rows[mode] = run([sys.executable, "-c", PLAIN, gl, str(args.count), str(out), mode, threads,
                          json.dumps(cam), str(poses)])
        shutil.rmtree(out)

    def pipeline(name, count, extra):
        folder = tmp / f"{gl}-{name}-{rep}"
        overrides = [f"renders.count={count}", f"output.dir={folder}",
                     f"output.shard_size={max(8, count // (4 * args.workers))}",
                     "renders.lighting.count=[2, 2]", "composites.count=0", *extra]
        rows[name] = run([sys.executable, "-c", PIPELINE, str(REPO), str(REPO / "recipes" / "demo.yaml"),
                          json.dumps(overrides), str(args.workers), gl])
        rows[name]["count"] = count
        shutil.rmtree(folder, ignore_errors=True)

    pipeline("pipeline", args.count, [])
    if args.phong:
        pipeline("phong", args.count, ["renders.shading=phong"])
    if args.startup_count:
        pipeline("startup", args.startup_count, [])
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=600, help="images per row")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--gl", default="osmesa", help="osmesa, egl, or osmesa,egl for both")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions; the median is printed")
    ap.add_argument("--startup-count", type=int, default=400, help="images of the start-up row (0: none)")
    ap.add_argument("--no-phong", dest="phong", action="store_false", help="leave out the phong row")
    ap.add_argument("--composites", type=int, default=0,
                    help="also run the composite and truncation rows with this many images (0: none)")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()

    from pvnet_data.spec import load_spec

    spec = load_spec(REPO / "recipes" / "demo.yaml")
    cam = {"width": spec.camera.width, "height": spec.camera.height, "K": [list(r) for r in spec.camera.K],
           "mesh": str(spec.resolve(spec.objects[0].mesh))}
    labels = {"plain": "plain pyrender loop, 1 process", "depth": "depth alone, 1 process",
              "pipeline": f"pvnet-data pipeline, {args.workers} workers",
              "phong": f"pipeline, shading phong, {args.workers} workers",
              "startup": f"pipeline, {args.startup_count} images, {args.workers} workers"}
    results, comp_reps = [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        poses = poses_file(tmp / "poses.npy", min(args.count, 1000))
        for gl in args.gl.split(","):
            reps = []
            for rep in range(args.repeat):
                rows = render_rows(args, cam, poses, tmp, gl, rep)
                reps.append(rows)
                if args.composites and gl == args.gl.split(",")[0]:
                    from composite_throughput import composite_rows

                    comp_reps.append(composite_rows(args.composites, args.workers, gl, tmp / f"comp-{rep}",
                                                    quick=True))
                print(f"  {gl} repetition {rep + 1}/{args.repeat} done", file=sys.stderr)
            for mode in labels:
                if mode not in reps[0]:
                    continue
                per = []
                for rows in reps:
                    r, base = rows[mode], rows["plain"]
                    n = r.get("count", args.count)
                    total, steady = n / r["total_s"], r["steady_n"] / r["steady_s"]
                    b_total, b_steady = args.count / base["total_s"], base["steady_n"] / base["steady_s"]
                    per.append({"img_per_s": total, "img_per_s_steady": steady, "ratio": total / b_total,
                                "ratio_steady": steady / b_steady, "first_s": r.get("first_s"),
                                "wall_s": r["wall_s"]})
                row = {"gl": gl, "row": mode, "label": labels[mode], "images": reps[0][mode].get("count", args.count),
                       "repeats": per}
                for key in ("img_per_s", "img_per_s_steady", "ratio", "ratio_steady", "wall_s"):
                    row[key] = median([p[key] for p in per])
                row["first_s"] = median([p["first_s"] for p in per]) if per[0]["first_s"] is not None else None
                results.append(row)
    print(f"{'platform':<8} {'row':<40} {'images':>6} {'img/s':>7} {'x plain':>8} {'img/s steady':>13} "
          f"{'x plain':>8} {'1st image s':>11}")
    for r in results:
        first = f"{r['first_s']:11.2f}" if r["first_s"] is not None else f"{'':>11}"
        print(f"{r['gl']:<8} {r['label']:<40} {r['images']:6d} {r['img_per_s']:7.1f} {r['ratio']:8.2f} "
              f"{r['img_per_s_steady']:13.1f} {r['ratio_steady']:8.2f} {first}")
    print(f"(median of {args.repeat} repetitions, each ratio against the plain loop of its own repetition; "
          f"{cam['width']}x{cam['height']}, {os.cpu_count()} CPUs)")
    if comp_reps:
        from composite_throughput import print_rows, summarize

        comp = summarize(comp_reps)
        print_rows(comp, args.composites, args.workers, args.gl.split(",")[0], args.repeat)
        results.append({"composites": comp})
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
