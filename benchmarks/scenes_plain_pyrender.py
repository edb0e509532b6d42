"""pvnet-data's scenes against the loop a user would write with pyrender alone,
and where a scene view's time goes; all in one run, on this machine.

    .venv/bin/python benchmarks/scenes_plain_pyrender.py [--scenes 4] [--views 6] [--repeat 2]
        [--size 640x480] [--breakdown] [--base CHECKOUT] [--parts 1,2] [--json FILE]

1. **Against a plain pyrender loop.** The whole command ``pvnet-data render
   recipes/scenes.yaml --set scenes.count=S --set scenes.views=V`` as a user
   types it (a worker per CPU; ``--workers N`` passes N)
   (a process of its own: start-up, planning, physics, exact labels, whole
   silhouettes, shards, manifest) against the whole loop below run as a
   process of its own (``--loop``), S scenes x V views at 640x480 each, in
   alternating order (ours first in odd repetitions); each ratio is the loop's
   wall time over ours in the same repetition, the median is printed.
   The loop is the same scene content, written as a user would: per scene a
   ``pyrender.Scene`` of the recipe's object (``recipes/assets/demo_object.obj``) 4
   times at random poses on the floor, 4 primitives (boxes, spheres,
   cylinders, cones of 3-10 cm, one colour each), five textured planes (the
   floor and four walls of a 2 x 2 x 2 m room, a 512 x 512 texture of colour blotches
   repeated every 0.5 m), a directional light from the ceiling and a spot
   light, both with shadow maps; one ``OffscreenRenderer`` for the run; per
   view a camera 0.35-1 m from a random instance looking at it, colour and
   depth (``SHADOWS_DIRECTIONAL | SHADOWS_SPOT``), then a ``SEG`` pass of
   the instances, and files written: the colour as JPEG, depth as a 16-bit
   PNG in millimetres, the instance ids as PNG (OpenCV). No physics, no
   annotations beyond the id image, no whole silhouettes. Each side has its
   own llvmpipe threads: the CLI asks for 1 a worker (``LP_NUM_THREADS``),
   pyrender alone gets Mesa's default, every CPU; ``--lp-threads N`` gives
   both N.
2. **Where a view's time goes** (``--breakdown``): ``benchmarks/
   _scenes_breakdown.py``'s timers on ``render_dataset`` of the same recipe in
   a process of its own: shadow maps, colour, labels, silhouettes, read-back,
   uploads, encoding, shard writing, set-up, other, in ms a view. With
   ``--base CHECKOUT`` (a checkout of the code before a change, run with this
   venv's packages) the same is measured for it, alternating with this
   checkout's, so that the two columns are before and after; the plain loop's
   own (pyrender's steps; its encoding and files are "other") is a third.
   No view of ours can cost less than its colour pass, which is the loop's
   too, pixel for pixel: the loop's total over that pass bounds what ours
   can be against it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCENES = REPO / "recipes" / "scenes.yaml"
OBJECT = REPO / "recipes" / "assets" / "demo_object.obj"
K640 = [[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]]

__all__ = ["plain_loop", "main"]


# --- the plain loop -------------------------------------------------------------------

def _look_at(eye, target):
    """An OpenGL camera pose (pyrender's: looking down -z, y up) at ``eye`` looking at ``target``."""
    import numpy as np

    z = eye - target
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, np.cross(z, x), z, eye
    return pose


def _room(texture):
    """The floor and four walls of a 2 x 2 x 2 m room, facing inwards, the texture repeated every 0.5 m."""
    import numpy as np
    import pyrender
    import trimesh

    s, h, tile = 1.0, 2.0, 0.5
    planes = [(np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], float),
               np.array([[0, 0], [2 * s, 0], [2 * s, 2 * s], [0, 2 * s]]) / tile)]
    for a, b in (((s, -s), (s, s)), ((s, s), (-s, s)), ((-s, s), (-s, -s)), ((-s, -s), (s, -s))):
        planes.append((np.array([[*a, 0], [*b, 0], [*b, h], [*a, h]], float),
                       np.array([[0, 0], [2 * s, 0], [2 * s, h], [0, h]]) / tile))
    meshes = []
    for corners, uv in planes:
        tm = trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False)
        material = pyrender.MetallicRoughnessMaterial(baseColorTexture=pyrender.Texture(source=texture,
                                                                                        source_channels="RGB"),
                                                      metallicFactor=0.0, roughnessFactor=0.9, doubleSided=True)
        meshes.append(pyrender.Mesh([pyrender.Primitive(positions=tm.vertices, normals=tm.vertex_normals,
                                                        texcoord_0=uv, indices=tm.faces, material=material)]))
    return meshes


def _primitive(rng):
    import numpy as np
    import trimesh

    size = rng.uniform(0.03, 0.1, size=3)
    kind = rng.integers(4)
    mesh = (trimesh.creation.box(extents=size) if kind == 0 else
            trimesh.creation.icosphere(subdivisions=2, radius=size[0] / 2) if kind == 1 else
            trimesh.creation.cylinder(radius=size[0] / 2, height=size[2], sections=24) if kind == 2 else
            trimesh.creation.cone(radius=size[0] / 2, height=size[2], sections=24))
    mesh.visual.vertex_colors = np.append(rng.integers(30, 256, size=3), 255)
    return mesh, float(mesh.bounds[0, 2])


def plain_loop(out: Path, scenes: int, views: int, width: int, height: int, seed: int = 0) -> int:
    """The loop of the module docstring; returns the views written."""
    import cv2
    import numpy as np
    import pyrender
    import trimesh

    if not hasattr(np, "infty"):  # pyrender 0.1.45's Mesh.bounds uses np.infty, gone in numpy 2: a user's fix
        np.infty = np.inf
    obj = trimesh.load(OBJECT, force="mesh")
    K = np.array(K640) * [[width / 640], [height / 480], [1]]
    rng = np.random.default_rng(seed)
    renderer = pyrender.OffscreenRenderer(width, height)
    out.mkdir(parents=True, exist_ok=True)
    n = 0
    for s in range(scenes):
        scene = pyrender.Scene(ambient_light=np.full(3, rng.uniform(0.1, 0.3)))
        texture = cv2.resize((rng.random((16, 16, 3)) * 255).astype(np.uint8), (512, 512))  # blotches
        for mesh in _room(texture):
            scene.add(mesh)
        seg, centres = {}, []
        for k in range(4):
            pose = trimesh.transformations.rotation_matrix(rng.uniform(0, 2 * np.pi), [0, 0, 1])
            pose[:3, 3] = [*rng.uniform(-0.3, 0.3, 2), -obj.bounds[0, 2]]
            seg[scene.add(pyrender.Mesh.from_trimesh(obj), pose=pose)] = k + 1
            centres.append(pose[:3, 3])
        for _ in range(4):
            mesh, bottom = _primitive(rng)
            scene.add(pyrender.Mesh.from_trimesh(mesh), pose=trimesh.transformations.translation_matrix(
                [*rng.uniform(-0.5, 0.5, 2), -bottom]))
        scene.add(pyrender.DirectionalLight(color=rng.uniform(0.5, 1.0, 3), intensity=rng.uniform(2, 4)),
                  pose=np.eye(4))  # straight down, from the ceiling
        spot = np.array([*rng.uniform(-0.8, 0.8, 2), 1.5])
        scene.add(pyrender.SpotLight(color=np.ones(3), intensity=rng.uniform(2, 6) * 2.0, outerConeAngle=0.6),
                  pose=_look_at(spot, np.zeros(3)))
        camera = scene.add(pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2], K[1, 2], 0.01, 10.0))
        for v in range(views):
            target = centres[rng.integers(4)]
            el, az, d = rng.uniform(np.radians(5), np.radians(89)), rng.uniform(0, 2 * np.pi), rng.uniform(0.35, 1.0)
            eye = target + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            scene.set_pose(camera, _look_at(eye, target))
            color, depth = renderer.render(scene, flags=pyrender.RenderFlags.SHADOWS_DIRECTIONAL
                                           | pyrender.RenderFlags.SHADOWS_SPOT)
            ids, _ = renderer.render(scene, flags=pyrender.RenderFlags.SEG, seg_node_map=seg)
            stem = out / f"{s:04d}_{v:03d}"
            cv2.imwrite(f"{stem}_rgb.jpg", color[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
            cv2.imwrite(f"{stem}_depth.png", np.clip(depth * 1000.0, 0, 65535).astype(np.uint16))
            cv2.imwrite(f"{stem}_ids.png", ids[..., 0])
            n += 1
    renderer.delete()
    return n


# --- 1. the whole command against the whole loop --------------------------------------

def _timed(cmd: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO)
    dt = time.perf_counter() - t0
    if run.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{run.stderr[-3000:]}")
    return dt


def against_plain(args, tmp: Path) -> dict:
    w, h = (int(x) for x in args.size.split("x"))
    env = {**os.environ, "PYOPENGL_PLATFORM": "osmesa"}
    if args.lp_threads:  # both sides' llvmpipe threads (pvnet-data's CLI asks for 1 a worker, pyrender alone all CPUs)
        env["LP_NUM_THREADS"] = str(args.lp_threads)
    cli = [str(Path(sys.executable).with_name("pvnet-data")), "render", str(SCENES), "--set",
           f"scenes.count={args.scenes}", "--set", f"scenes.views={args.views}", "--quiet"]
    if args.workers is not None:  # left out: the command's own default, a worker per CPU
        cli += ["--workers", str(args.workers)]
    loop = [sys.executable, str(Path(__file__).resolve()), "--loop", "--scenes", str(args.scenes),
            "--views", str(args.views), "--size", args.size]
    reps = []
    for rep in range(args.repeat):
        row = {}
        for which in (("ours", "plain") if rep % 2 == 0 else ("plain", "ours")):
            out = tmp / f"{which}{rep}"
            cmd = cli + ["--set", f"output.dir={out}"] if which == "ours" else loop + ["--out", str(out)]
            row[which] = _timed(cmd, env)
            print(f"  repetition {rep + 1}/{args.repeat}: {which} {row[which]:.1f} s", file=sys.stderr)
        row["ratio"] = row["plain"] / row["ours"]
        row["order"] = "ours first" if rep % 2 == 0 else "plain first"
        reps.append(row)
    if (w, h) != (640, 480):
        print("  (the command renders the recipe's 640x480; --size applies to the loop only)", file=sys.stderr)
    return {"scenes": args.scenes, "views": args.views, "repeats": reps,
            "ratio": statistics.median(r["ratio"] for r in reps)}


# --- 2. where a view's time goes, before and after -------------------------------------

def _child_breakdown(args, checkout: Path, out: Path) -> dict:
    code = ("import sys, json, importlib.util; from pathlib import Path; root = Path(sys.argv[1]); "
            "sys.path.insert(0, str(root)); sys.path.insert(1, sys.argv[2]);\n"
            "class F:\n"
            "    @classmethod\n"
            "    def find_spec(cls, name, path=None, target=None):\n"
            "        if name != 'pvnet_data.renderers': return None\n"
            "        return importlib.util.spec_from_file_location(name, root / 'renderers' / '__init__.py', "
            "submodule_search_locations=[str(root / 'renderers')])\n"
            "sys.meta_path.insert(0, F)\n"
            "from _scenes_breakdown import breakdown\n"
            "r = breakdown(root / 'recipes' / 'scenes.yaml', json.loads(sys.argv[3]), 'osmesa', Path(sys.argv[4]))\n"
            "print(json.dumps(r))\n")
    overrides = [f"scenes.count={args.scenes}", f"scenes.views={args.views}"]
    run = subprocess.run([sys.executable, "-c", code, str(checkout), str(Path(__file__).resolve().parent),
                          json.dumps(overrides), str(out)], capture_output=True, text=True, cwd=out.parent)
    if run.returncode != 0:
        raise SystemExit(f"the breakdown of {checkout} failed:\n{run.stderr[-3000:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def _plain_child(args, out: Path) -> dict:
    code = ("import sys, json; from pathlib import Path; sys.path.insert(0, sys.argv[1])\n"
            "from _scenes_breakdown import plain_breakdown\nfrom scenes_plain_pyrender import plain_loop\n"
            "n, v = int(sys.argv[3]), int(sys.argv[4])\n"
            "r = plain_breakdown(lambda out: plain_loop(out, n, v, 640, 480), Path(sys.argv[2]))\n"
            "print(json.dumps(r))\n")
    run = subprocess.run([sys.executable, "-c", code, str(Path(__file__).resolve().parent), str(out),
                          str(args.scenes), str(args.views)], capture_output=True, text=True, cwd=out.parent)
    if run.returncode != 0:
        raise SystemExit(f"the plain loop's breakdown failed:\n{run.stderr[-3000:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def breakdowns(args, tmp: Path) -> dict:
    sides = {"after": REPO} if args.base is None else {"before": args.base, "after": REPO}
    rows: dict = {k: [] for k in (*sides, "plain loop")}
    for rep in range(args.repeat):
        for label in (list(sides) + ["plain loop"] if rep % 2 == 0 else ["plain loop"] + list(sides)[::-1]):
            out = tmp / f"bd-{label.replace(' ', '-')}{rep}"
            rows[label].append(_plain_child(args, out) if label == "plain loop" else
                               _child_breakdown(args, sides[label], out))
            print(f"  breakdown {label} {rep + 1}/{args.repeat}: {rows[label][-1]['total_s']:.1f} s", file=sys.stderr)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--views", type=int, default=6)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--size", default="640x480", help="the loop's image size (the recipe's is 640x480)")
    ap.add_argument("--parts", default="1", help="1: against the plain loop; 2: the breakdown (or --breakdown)")
    ap.add_argument("--breakdown", action="store_true", help="also part 2")
    ap.add_argument("--workers", type=int, default=None,
                    help="1: the command's --workers (default: left out, as a user types it: a worker per CPU)")
    ap.add_argument("--lp-threads", type=int, default=None,
                    help="1: LP_NUM_THREADS for both sides (default: each its own: the CLI 1 a worker, the loop "
                         "Mesa's, every CPU)")
    ap.add_argument("--base", type=Path, default=None, help="2: a checkout of the code before, measured too")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--loop", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.loop:  # the plain loop, as a process of its own
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        w, h = (int(x) for x in args.size.split("x"))
        plain_loop(args.out, args.scenes, args.views, w, h)
        return
    parts = {int(p) for p in args.parts.split(",") if p.strip()} | ({2} if args.breakdown else set())
    load = os.getloadavg()
    vs = bd = None
    with tempfile.TemporaryDirectory(prefix="scenes-plain-") as tmp:
        if 1 in parts:
            print("1. the whole command against the plain pyrender loop", file=sys.stderr)
            vs = against_plain(args, Path(tmp))
        if 2 in parts:
            print("2. where a view's time goes", file=sys.stderr)
            bd = breakdowns(args, Path(tmp))
    print(f"\nload average {load[0]:.2f} at the start, {os.getloadavg()[0]:.2f} at the end; "
          f"{len(os.sched_getaffinity(0))} CPUs; OSMesa")
    if vs:
        workers = args.workers or f"{os.cpu_count()} (the default)"
        print(f"\n1. {vs['scenes']} scenes x {vs['views']} views, 640x480, --workers {workers}, "
              "whole command against whole loop")
        for r in vs["repeats"]:
            print(f"  pvnet-data render {r['ours']:.1f} s, plain pyrender loop {r['plain']:.1f} s: "
                  f"ours {r['ratio']:.2f}x the loop's speed ({r['order']})")
        print(f"  median: ours {vs['ratio']:.2f}x the plain loop")
    if bd:
        from _scenes_breakdown import report_breakdown

        report_breakdown(bd)
    if args.json:
        args.json.write_text(json.dumps({"against_plain": vs, "breakdown": bd}, indent=1))


if __name__ == "__main__":
    main()
