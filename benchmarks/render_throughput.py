"""Renders per second: the pvnet-data pipeline, end to end into shards, against a
plain single-process pyrender loop measured in the same run on the same mesh.

    .venv/bin/python benchmarks/render_throughput.py [--count 600] [--workers 2] [--gl osmesa]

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

Each row runs in its own process, so that every one of them picks its OpenGL
platform afresh. Figures go to stdout as a table and, with --json, to a file.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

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
sys.path.insert(0, sys.argv[1])
from pvnet_data.spec import load_spec
from pvnet_data import render_dataset
from pvnet_data.generation import jobs as engine
from renderers import RendererFactory
spec = load_spec(sys.argv[2], json.loads(sys.argv[3]))
workers, gl = int(sys.argv[4]), sys.argv[5]
first = {}
import tqdm as _tqdm
class Bar(_tqdm.tqdm):
    def update(self, n=1):
        if "t" not in first:
            first["t"] = time.perf_counter()
        return super().update(n)
engine.tqdm = Bar  # the job engine's progress bar: its first update is the first image
t0 = time.perf_counter()
render_dataset(spec, RendererFactory(gl, 1), workers=workers, progress=True, gl=gl)
t1 = time.perf_counter()
n = spec.renders.count * len(spec.objects)
print(json.dumps({"total_s": t1 - t0, "steady_s": t1 - first["t"], "steady_n": n - 1}))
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
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if r.returncode != 0:
        raise SystemExit(f"benchmark step failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=600, help="images per row")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--gl", default="osmesa", help="osmesa, egl, or osmesa,egl for both")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args()

    from pvnet_data.spec import load_spec

    spec = load_spec(REPO / "recipes" / "demo.yaml")
    cam = {"width": spec.camera.width, "height": spec.camera.height, "K": [list(r) for r in spec.camera.K],
           "mesh": str(spec.resolve(spec.objects[0].mesh))}
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        poses = poses_file(tmp / "poses.npy", min(args.count, 1000))
        for gl in args.gl.split(","):
            rows = {}
            for mode, threads in (("plain", "0"), ("depth", "0")):
                out = tmp / f"{gl}-{mode}"
                out.mkdir()
                rows[mode] = run([sys.executable, "-c", PLAIN, gl, str(args.count), str(out), mode, threads,
                                  json.dumps(cam), str(poses)])
            overrides = [f"renders.count={args.count}", f"output.dir={tmp / f'{gl}-pipeline'}",
                         f"output.shard_size={max(8, args.count // (4 * args.workers))}",
                         "renders.lighting.count=[2, 2]", "composites.count=0"]
            rows["pipeline"] = run([sys.executable, "-c", PIPELINE, str(REPO), str(REPO / "recipes" / "demo.yaml"),
                                    json.dumps(overrides), str(args.workers), gl])
            base = args.count / rows["plain"]["total_s"]
            base_steady = rows["plain"]["steady_n"] / rows["plain"]["steady_s"]
            for mode, label in (("plain", "plain pyrender loop, 1 process"), ("depth", "depth alone, 1 process"),
                                ("pipeline", f"pvnet-data pipeline, {args.workers} workers")):
                r = rows[mode]
                total = args.count / r["total_s"]
                steady = r["steady_n"] / r["steady_s"]
                results.append({"gl": gl, "row": mode, "label": label, "images": args.count,
                                "img_per_s": total, "img_per_s_steady": steady,
                                "ratio": total / base, "ratio_steady": steady / base_steady})
    print(f"{'platform':<8} {'row':<36} {'img/s':>7} {'x plain':>8} {'img/s steady':>13} {'x plain':>8}")
    for r in results:
        print(f"{r['gl']:<8} {r['label']:<36} {r['img_per_s']:7.1f} {r['ratio']:8.2f} "
              f"{r['img_per_s_steady']:13.1f} {r['ratio_steady']:8.2f}")
    print(f"({args.count} images of {cam['width']}x{cam['height']} per row, {os.cpu_count()} CPUs)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
