"""What the Cycles backend (``renders.renderer: cycles``) costs per image,
against a plain bpy loop that renders the same scene with the same Cycles
settings in the same run, what a Blender worker's memory does over a long
loop, and where one image's time goes. Run by hand (not a test):

    PVNET_DATA_BLENDER_PYTHON=/tmp/cyc/venv/bin/python .venv/bin/python benchmarks/cycles_throughput.py \\
        [--quick] [--parts 1,2,3] [--samples 16,50] [--size 640x480] [--images 4] [--repeat 3] [--no-tile]
        [--scene-views 2] [--scene-size 320x240] [--mem-images 500] [--mem-size 160x120] [--mem-samples 1]
        [--share-images 4] [--share-small 1] [--threads 2] [--plain-output png|exr] [--plain-persistent 1]
        [--json FILE]

(3 to 5 minutes with the defaults on this project's 2-core machine; figures in
docs/benchmarks.md, "Cycles backend".)

Both sides render the demo object (``recipes/demo.yaml``'s, ``recipes/assets/
demo_object.obj``) at poses and lights drawn as the renders part draws them
(``sample_rng(seed, 'renders', i)``, ``sample_view``, ``sample_lighting``),
LINEMOD's K scaled to the image size, the full frame, with ``CyclesSpec``'s
defaults (light paths 8/4/4/8/8, Blackman-Harris 1.5 px, lamp radius 5 cm, no
denoiser) but ``--samples`` and ``--threads`` (2: both cores). Each image of the
baseline gets the very seed that ours derives for it (``_render_seed``).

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
   clock) and ``geometry.render`` and ``_call`` wrapped here. Means over
   ``--share-images`` images after a warm-up image; also (``--share-small``)
   at the memory loop's size and samples, where the fixed costs show. The
   baseline's parts (set-up, sync, path tracing, write, read back) come with
   part 1, from the same ``render_stats`` handler.

``--quick`` runs all parts at tiny sizes (a smoke test, about a minute); its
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

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

DEMO = REPO / "recipes" / "demo.yaml"
SCENES = REPO / "recipes" / "scenes.yaml"
DEMO_OBJ = REPO / "recipes" / "assets" / "demo_object.obj"
PLAIN = Path(__file__).resolve().with_name("cycles_plain_bpy.py")
OBJ_ID = 1
WARM_INDEX = 100_000  # the warm-up pose's index: outside the timed ones


# --- the machine --------------------------------------------------------------------

def machine() -> dict:
    info = {"nproc": len(os.sched_getaffinity(0)), "python": platform.python_version(),
            "platform": platform.platform(), "loadavg_start": os.getloadavg()}
    try:
        models = [ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                  if ln.startswith("model name")]
        info["cpu_model"] = models[0] if models else "unknown"
        for ln in Path("/proc/meminfo").read_text().splitlines():
            if ln.startswith("MemTotal:"):
                info["mem_total_gib"] = round(int(ln.split()[1]) / 2 ** 20, 1)
    except OSError:
        pass
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, check=False).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, check=False).stdout.strip()
    info["commit"] = head + (" (with uncommitted changes)" if dirty else "")
    return info


def gl_renderer() -> str | None:
    try:
        from OpenGL import GL

        name = GL.glGetString(GL.GL_RENDERER)
        return name.decode() if isinstance(name, bytes) else None
    except Exception:
        return None


def rss_mib(pid: int | str = "self") -> float:
    try:
        for ln in Path(f"/proc/{pid}/status").read_text().splitlines():
            if ln.startswith("VmRSS:"):
                return int(ln.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


_TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int | str = "self") -> float:
    """User + system CPU seconds of a process, all its threads (``/proc/PID/stat``)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _TICK
    except (OSError, IndexError, ValueError):
        return float("nan")


def parse_size(size: str) -> tuple[int, int]:
    w, h = (int(x) for x in size.lower().split("x"))
    return w, h


# --- what both sides render -----------------------------------------------------------

class Poses:
    """The demo recipe's object, camera and draws (as ``RenderContext.make_sample``)."""

    def __init__(self, size: str):
        from pvnet_data.assets.models import spec_models
        from pvnet_data.spec import load_spec

        self.spec = load_spec(DEMO, [])
        self.model = spec_models(self.spec)[0]
        self.width, self.height = parse_size(size)
        K = np.asarray(self.spec.camera.K, np.float64).copy()
        K[0] *= self.width / self.spec.camera.width
        K[1] *= self.height / self.spec.camera.height
        self.K = K
        self.center = np.asarray(self.model.info.center_3d, np.float64)

    def draw(self, index: int):
        from pvnet_data.generation.sampling import sample_lighting, sample_rng, sample_view

        rng = sample_rng(self.spec.seed, "renders", index)
        view = sample_view(rng, self.spec.renders.viewpoints, self.center, self.K)
        R, t = view.R_cam_from_obj, view.t_cam_from_obj
        return R, t, sample_lighting(rng, self.spec.renders.lighting, R @ self.center + t)


def cycles_settings(args, samples: int) -> dict:
    from pvnet_data.spec.cycles import CyclesSpec

    return CyclesSpec(samples=samples, threads=args.threads).model_dump()


def plain_job(ours, settings: dict, poses: Poses, R, t, lighting) -> dict:
    """The baseline's request for the image that ``ours.render`` draws: the
    camera, near and far, lamps (world frame, W = 4 pi cd) and seed ours uses."""
    from pvnet_data.renderers.cycles_renderer import _render_seed

    W, H, K = poses.width, poses.height, poses.K
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64).reshape(3)
    center = np.asarray(ours._meshes[OBJ_ID].bounds).mean(axis=0)
    z, radius = float((R @ center + t)[2]), ours._radius[OBJ_ID]
    lamps = [{"position": (R.T @ (np.asarray(l.position_cam, np.float64) - t)).tolist(),
              "color": np.asarray(l.color, np.float64).tolist(), "power": 4.0 * np.pi * float(l.intensity),
              "radius": settings["lamp_radius_m"]} for l in lighting.lights]
    return {"camera": ours._camera(R, t, K, W, H, max(1e-3, z - 1.5 * radius), z + 1.5 * radius + 1e-3),
            "lights": lamps, "ambient": np.asarray(lighting.ambient, np.float64).tolist(),
            "seed": _render_seed(settings["seed"], [OBJ_ID, W, H], R, t, K)}


class PlainBpy:
    """``benchmarks/cycles_plain_bpy.py`` in Blender's Python: JSON lines in, JSON lines out."""

    def __init__(self, settings: dict, output: str, persistent: bool = True):
        from pvnet_data.renderers.cycles_env import blender_python

        t0 = time.perf_counter()
        self.log = tempfile.TemporaryFile()
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        self.proc = subprocess.Popen([str(blender_python()), str(PLAIN)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.log, env=env, text=True, bufsize=1)
        self.ready = self._answer()
        keys = ("samples", "max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                "transparent_max_bounces", "threads", "filter_width")
        self.ask({"op": "init", "output": output, "persistent": bool(persistent), **{k: settings[k] for k in keys}})
        self.start_s = time.perf_counter() - t0

    def _answer(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            self.log.seek(0)
            raise RuntimeError("the plain bpy loop stopped: " + self.log.read().decode(errors="replace")[-3000:])
        out = json.loads(line)
        if "error" in out:
            raise RuntimeError(f"the plain bpy loop failed: {out['traceback']}")
        return out

    def ask(self, request: dict) -> dict:
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        return self._answer()

    def rss(self) -> float:
        return rss_mib(self.proc.pid)

    def close(self) -> None:
        try:
            self.ask({"op": "close"})
            self.proc.wait(timeout=10)
        except Exception:
            self.proc.kill()
        self.log.close()


def new_ours(settings: dict):
    from pvnet_data.renderers import create_renderer

    ours = create_renderer("osmesa", 1, "cycles", "pbr", settings)
    return ours


def compare_images(ours_rgb: np.ndarray, ours_mask: np.ndarray, plain: np.ndarray) -> dict:
    """Ours (straight sRGB in the mask) against the baseline's PNG (straight
    alpha); None for the baseline's EXR (linear, its channels by name)."""
    if plain.dtype != np.uint8:
        return None
    alpha = plain[..., 3]
    theirs = alpha >= 128
    inter = int(np.count_nonzero(ours_mask & theirs))
    union = int(np.count_nonzero(ours_mask | theirs))
    inner = ours_mask & (alpha == 255)
    a = ours_rgb[inner].astype(np.float64)
    b = plain[..., :3][inner].astype(np.float64)
    return {"mask_px": int(ours_mask.sum()), "iou": inter / max(union, 1),
            "mean_abs_diff": float(np.abs(a - b).mean()) if len(a) else float("nan"),
            "mean_ours": float(a.mean()) if len(a) else float("nan"),
            "mean_plain": float(b.mean()) if len(b) else float("nan")}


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
    plain.ask({"op": "object", "path": str(DEMO_OBJ), **material_of(ours)})
    plain.ask({"op": "render", "jobs": [plain_job(ours, settings, poses, R, t, lighting)]})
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
                        c0 = cpu_s() + cpu_s(ours._proc.pid)
                        t0 = time.perf_counter()
                        out = ours.render(OBJ_ID, R, t, poses.K, poses.width, poses.height, lighting)
                        row["ours_s"].append(time.perf_counter() - t0)
                        row["ours_cpu_s"].append(cpu_s() + cpu_s(ours._proc.pid) - c0)
                        if index == 0:
                            first_ours = (out.rgb.copy(), out.mask.copy())
                    elif side == "tile":
                        t0 = time.perf_counter()
                        render_object(ours, poses.model, R, t, poses.K, poses.width, poses.height, lighting)
                        row["tile_s"].append(time.perf_counter() - t0)
                        row["tile_px"].append(int(ours.last_index.shape[0]))
                    else:
                        job = plain_job(ours, settings, poses, R, t, lighting)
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
        worker_rss, ours_rss, plain_rss = rss_mib(ours._proc.pid), rss_mib(), plain.rss()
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


def material_of(ours) -> dict:
    """The roughness and metallic that ours gives the demo mesh (pyrender's
    reading of its OBJ material), for the baseline's imported material."""
    import pyrender

    m = pyrender.Mesh.from_trimesh(ours._meshes[OBJ_ID], smooth=True).primitives[0].material
    rough = 1.0 if getattr(m, "roughnessFactor", None) is None else float(m.roughnessFactor)
    metal = 1.0 if getattr(m, "metallicFactor", None) is None else float(m.metallicFactor)
    return {"roughness": rough, "metallic": metal}


# --- 1b. a placed scene -----------------------------------------------------------------

def scene_payload(ours, scene, settings: dict, npz: Path) -> dict:
    """The scene as the baseline builds it in bpy: the arrays ours sends its
    worker (pyrender's primitives, the room), in an ``.npz``."""
    from pvnet_data.renderers.cycles_renderer import scene_message

    header, arrays = scene_message(scene, settings["lamp_radius_m"])
    np.savez(npz, **arrays)
    return {**header, "npz": str(npz)}


def per_scene_image(args, samples: int, tmp: Path) -> dict:
    from pvnet_data.generation.sampling import sample_rng
    from pvnet_data.generation.scenes import scene_context
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import load_spec

    from pvnet_data.renderers.cycles_renderer import _render_seed, hash_key

    W, H = parse_size(args.scene_size)
    spec = load_spec(SCENES, ["renders.renderer=cycles", f"cycles.samples={samples}", f"cycles.threads={args.threads}",
                              "scenes.count=2", f"scenes.views={args.scene_views}", *size_overrides(args.scene_size)])
    settings = spec.cycles.model_dump()
    print(f"1b. a placed scene, {samples} samples, {W}x{H}: set-up", file=sys.stderr)
    ctx = scene_context(spec, RendererFactory.for_spec(spec, "osmesa", 1, workers=1))
    ours = ctx.renderer
    plain = PlainBpy(settings, args.plain_output, args.plain_persistent)
    K = np.asarray(spec.camera.K, np.float64)
    try:
        setup = ctx.setup(0)
        scene = setup.scene
        views = []
        for v in range(200):
            if len(views) == args.scene_views + 1:
                break
            view, _ = ctx._draw_view(sample_rng(spec.seed, "scenes", v), setup)
            if view is not None:
                views.append(view[:2])
        warm, views = views[0], views[1:]
        t0 = time.perf_counter()
        ours.render_scene(scene, *warm, K, W, H)
        ours_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        plain.ask(scene_payload(ours, scene, settings, tmp / "scene.npz"))
        plain_setup = time.perf_counter() - t0

        def job(R, t, dump=None):
            seed = _render_seed(settings["seed"], [hash_key(scene.key), W, H], R, t, K)
            j = {"camera": ours._camera(R, t, K, W, H, 0.01, 4.0 * scene.extent_m + 1.0), "seed": seed}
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
                        c0 = cpu_s() + cpu_s(ours._proc.pid)
                        t0 = time.perf_counter()
                        out = ours.render_scene(scene, R, t, K, W, H)
                        row["ours_s"].append(time.perf_counter() - t0)
                        row["ours_cpu_s"].append(cpu_s() + cpu_s(ours._proc.pid) - c0)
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


def size_overrides(size: str) -> list[str]:
    from pvnet_data.spec import load_spec

    spec = load_spec(SCENES, [])
    w, h = parse_size(size)
    K = np.asarray(spec.camera.K, np.float64).copy()
    K[0] *= w / spec.camera.width
    K[1] *= h / spec.camera.height
    return [f"camera.width={w}", f"camera.height={h}", f"camera.K={json.dumps(K.tolist())}"]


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
            rows.append({"image": i + 1, "worker_mib": rss_mib(ours._proc.pid), "ours_mib": rss_mib(),
                         "elapsed_s": time.perf_counter() - t_start})
    ours_s = time.perf_counter() - t_start
    jobs = [plain_job(ours, settings, poses, *poses.draw(i)) for i in range(N)]
    material = material_of(ours)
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
        argv = [sys.executable, str(Path(__file__).resolve()), "--mem-child", str(out),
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
_render = W.Worker._render


def _timed_render(self, seed):
    marks["op_start"] = time.monotonic()
    out = _render(self, seed)
    marks["read_end"] = time.monotonic()
    return out


W.Worker._render = _timed_render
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
    import pvnet_data.renderers.cycles_renderer as cr

    wrapper = tmp / "timed_worker.py"
    wrapper.write_text(WRAPPER.format(renderers=str(REPO / "renderers")))
    saved, cr._WORKER = cr._WORKER, wrapper
    settings = cycles_settings(args, samples)
    try:
        ours = new_ours(settings)
        ours.add_object(OBJ_ID, poses.model.mesh)
        geometry_render, call = ours.geometry.render, ours._call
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

        ours.geometry.render, ours._call = timed_geometry, timed_call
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
    finally:
        cr._WORKER = saved
    mean = {k: statistics.mean(r[k] for r in rows) for k in ("total", *(k for k, _ in PARTS))}
    return {"samples": samples, "size": f"{poses.width}x{poses.height}", "images": len(rows), "mean_s": mean,
            "share": {k: mean[k] / mean["total"] for k, _ in PARTS}, "rows": rows}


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
    ap.add_argument("--parts", default="1,2,3", help="which parts to run, e.g. 1,3")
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
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    ap.add_argument("--mem-child", type=Path, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.quick:
        args.size, args.images, args.repeat, args.samples = "160x120", 2, 2, "2,4"
        args.mem_images, args.mem_size, args.share_images = min(args.mem_images, 30), "64x48", 2
        args.scene_views, args.scene_size = min(args.scene_views, 2), "160x120"
    if args.mem_child is not None:  # part 2 in a fresh process, as a worker
        args.mem_child.write_text(json.dumps(memory(args)))
        return
    parts = {int(p) for p in args.parts.split(",") if p.strip()}
    samples = [int(s) for s in args.samples.split(",") if s.strip()]
    m = machine()
    t_start = time.perf_counter()
    tp, sc, mem, sh = [], [], None, []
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
    if 2 in parts:
        mem = memory_in_child(args)
    m["gl"] = next((r["gl"] for r in tp if r.get("gl")), None) or gl_renderer()
    m["blender"] = next((r["blender"] for r in tp), None)
    m["loadavg_end"] = os.getloadavg()
    m["elapsed_s"] = time.perf_counter() - t_start
    report(m, tp, sc, mem, sh, args)
    print("\n(command: PVNET_DATA_BLENDER_PYTHON=... python benchmarks/cycles_throughput.py "
          + " ".join(sys.argv[1:]) + ")")
    if args.json:
        args.json.write_text(json.dumps({"machine": m, "per_image": tp, "scene": sc, "memory": mem, "shares": sh,
                                         "argv": sys.argv[1:]}, indent=1, default=str))


if __name__ == "__main__":
    main()
