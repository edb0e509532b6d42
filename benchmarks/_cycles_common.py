"""What the parts of ``benchmarks/cycles_throughput.py`` share: the machine,
the poses both sides render, the baseline's process (``cycles_plain_bpy.py``)
and the requests it gets, which are the backend's own (the builders of
``renderers/cycles_messages.py``, through ``CyclesRenderer``'s request methods)."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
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


def cycles_settings(args, samples: int):
    """``CyclesSpec``'s defaults but ``samples`` and ``--threads``."""
    from pvnet_data.spec.cycles import CyclesSpec

    return CyclesSpec(samples=samples, threads=args.threads)


def plain_job(ours, poses: Poses, R, t, lighting) -> dict:
    """The baseline's request for the image that ``ours.render`` draws: the
    camera, lamps and ambient light of ours' own ``render`` request (its
    builder: lamps in the object's frame, W = 4 pi cd), and its seed."""
    camera = ours.object_camera(OBJ_ID, R, t, poses.K, poses.width, poses.height)
    header, _ = ours.render_request(OBJ_ID, camera, lighting)
    return {k: header[k] for k in ("camera", "lights", "ambient", "seed")}


class PlainBpy:
    """``benchmarks/cycles_plain_bpy.py`` in Blender's Python: JSON lines in, JSON lines out."""

    def __init__(self, settings, output: str, persistent: bool = True):
        from pvnet_data.renderers.cycles_env import blender_python
        from pvnet_data.renderers.cycles_messages import init_message

        t0 = time.perf_counter()
        self.log = tempfile.TemporaryFile()
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        self.proc = subprocess.Popen([str(blender_python()), str(PLAIN)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=self.log, env=env, text=True, bufsize=1)
        self.ready = self._answer()
        self.ask({**init_message(settings)[0], "output": output, "persistent": bool(persistent)})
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


def new_ours(settings):
    from pvnet_data.renderers import create_renderer

    return create_renderer("osmesa", 1, "cycles", "pbr", settings)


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


def material_of(mesh) -> dict:
    """The roughness and metallic that ours gives ``mesh`` (its first
    primitive's own factors, as pyrender reads its OBJ material), for the
    baseline's imported material."""
    from pvnet_data.renderers.cycles_messages import own_factors

    own = own_factors(mesh)[0]
    return {"roughness": own.roughness, "metallic": own.metallic}


def size_overrides(size: str) -> list[str]:
    from pvnet_data.spec import load_spec

    spec = load_spec(SCENES, [])
    w, h = parse_size(size)
    K = np.asarray(spec.camera.K, np.float64).copy()
    K[0] *= w / spec.camera.width
    K[1] *= h / spec.camera.height
    return [f"camera.width={w}", f"camera.height={h}", f"camera.K={json.dumps(K.tolist())}"]

