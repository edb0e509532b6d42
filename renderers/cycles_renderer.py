"""Blender Cycles as a :class:`pvnet_data.generation.renderer.Renderer`:
path-traced colour, exact labels.

**Labels from the geometry, colour from Cycles.** Depth, masks and the
instance ids come from pyrender's geometry passes (a depth-only pass for one
object, the segmentation pass for a scene), single-sampled at pixel centres
and tested against ray casting, exactly as with ``renderer: pyrender``; this
is what BlenderProc's BOP writer does. Cycles draws the colour, in a Blender
process of its own (:mod:`renderers.cycles_worker`), with the same camera
(exactly K: ``docs/design/cycles.md``), pose, lights, materials and room.
Every colour render also brings back Cycles' object-index pass, its own
silhouette of each instance, sampled at pixel centres; it is compared with
the stored mask on every render, and a disagreement larger than
:data:`MAX_DISAGREEMENT` stops the run (``tests/renderers/test_cycles.py``
checks it per instance). Where the film's antialiasing blends an edge pixel
of the object with the transparent background, the colour is divided by the
pixel's coverage, so the object's own colour fills the mask to its edge (as
pyrender's single-sampled colour does) and the part pastes it as usual.

**Determinism.** Each render's seed is ``cycles.seed`` plus a digest of what
it draws (object, pose, K, size), so it is the same on any worker; Cycles on a
CPU with a fixed seed gives the same bytes (denoising off). Threads do not
change the result. The seed is not enough: Cycles' noise also depends on the
order of its objects and lights, so the worker builds Cycles' scene afresh for
every render but a further view of the scene it drew just before
(:meth:`renderers.cycles_worker.Worker._render`): what a sample looks like
does not depend on what its Blender process drew before.

**Units.** pyrender's point and spot lights are in candela, Blender's in
watts: power = 4 pi intensity (the same radiance for a diffuse surface);
directional lights' lux are Blender sun strength; the ambient light is the
world's colour. So a spec looks alike under both backends, and Cycles adds
soft shadows, interreflection and the environment light.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from pvnet_data.errors import PvnetDataError
from pvnet_data.generation.renderer import RenderResult

from .colour import linear_to_srgb8
from .cycles_env import blender_python
from .cycles_protocol import ProtocolError, read_message, write_message

__all__ = ["CyclesRenderer", "MAX_DISAGREEMENT", "check_silhouette", "scene_message"]

#: The most pixels Cycles' silhouette of an instance may differ from the
#: stored mask in: this many, plus 1 % of the mask's area (both are sampled at
#: pixel centres; a few boundary pixels may round differently).
MAX_DISAGREEMENT = (4, 0.01)

_WORKER = Path(__file__).resolve().with_name("cycles_worker.py")


def _settings_header(settings: dict) -> dict:
    keys = ("samples", "denoise", "max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
            "transparent_max_bounces", "threads", "device", "filter_width")
    return {"op": "init", **{k: settings[k] for k in keys}}


def _primitive_payload(primitives, prefix: str, material=None) -> tuple[list, dict]:
    """pyrender primitives (the mesh as pyrender reads it, so that both
    backends get the same colours) as headers and arrays for the worker."""
    heads, arrays = [], {}
    for k, p in enumerate(primitives):
        m = p.material
        base = np.asarray(getattr(m, "baseColorFactor", None) if getattr(m, "baseColorFactor", None) is not None
                          else [1.0, 1.0, 1.0, 1.0], np.float64)
        roughness = float(getattr(m, "roughnessFactor", 1.0) if getattr(m, "roughnessFactor", None) is not None else 1.0)
        metallic = float(getattr(m, "metallicFactor", 1.0) if getattr(m, "metallicFactor", None) is not None else 1.0)
        if material is not None:
            base = base.copy()
            base[:3] = np.clip(base[:3] * np.asarray(material.color_scale), 0.0, 1.0)
            roughness = roughness if material.roughness is None else float(material.roughness)
            metallic = metallic if material.metallic is None else float(material.metallic)
        key = f"{prefix}p{k}_"
        arrays[key + "positions"] = np.asarray(p.positions, np.float32)
        arrays[key + "indices"] = np.asarray(p.indices, np.int32)
        if p.normals is not None:
            arrays[key + "normals"] = np.asarray(p.normals, np.float32)
        if p.color_0 is not None:
            arrays[key + "color"] = np.asarray(p.color_0, np.float32)
        texture = getattr(m, "baseColorTexture", None)
        if texture is not None and p.texcoord_0 is not None:
            arrays[key + "uv"] = np.asarray(p.texcoord_0, np.float32)
            source = np.asarray(texture.source)
            if source.dtype != np.uint8:
                source = np.clip(np.rint(source * (255.0 if source.max() <= 1.0 else 1.0)), 0, 255).astype(np.uint8)
            arrays[key + "texture"] = source
        heads.append({"base_color": base[:3].tolist(), "roughness": roughness, "metallic": metallic})
    return heads, arrays


def scene_message(scene, lamp_radius_m: float) -> tuple[dict, dict]:
    """A :class:`pvnet_data.generation.scene.Scene` as the worker's ``scene``
    request (header, arrays): objects as pyrender reads their meshes, with their
    materials and poses; the room's surfaces; the lamps."""
    import pyrender

    objects, arrays = [], {}
    for j, obj in enumerate(scene.objects):
        heads, a = _primitive_payload(pyrender.Mesh.from_trimesh(obj.mesh, smooth=True).primitives, f"o{j}_",
                                      obj.material)
        objects.append({"primitives": heads, "T_world_from_obj": np.asarray(obj.T_world_from_obj).tolist()})
        arrays.update(a)
    surfaces = []
    for s, surface in enumerate(scene.surfaces):
        m, key = surface.mesh, f"s{s}_"
        arrays[key + "positions"] = np.asarray(m.vertices, np.float32)
        arrays[key + "indices"] = np.asarray(m.faces, np.int32)
        arrays[key + "normals"] = np.asarray(m.vertex_normals, np.float32)
        glow = None
        if surface.emissive:
            glow = (surface.texture.reshape(-1, 3)[0].astype(np.float64) / 255.0).tolist()
        else:
            arrays[key + "uv"] = np.asarray(m.visual.uv, np.float32)
            arrays[key + "texture"] = np.ascontiguousarray(surface.texture)
        surfaces.append({"emissive": bool(surface.emissive), "glow": glow})
    lights = [{"kind": l.kind, "T_world_from_light": np.asarray(l.T_world_from_light).tolist(),
               "color": np.asarray(l.color, np.float64).tolist(), "intensity": float(l.intensity),
               "cone_rad": float(l.cone_rad), "radius": float(lamp_radius_m)} for l in scene.lights]
    header = {"op": "scene", "key": repr(scene.key), "objects": objects, "surfaces": surfaces, "lights": lights,
              "ambient": np.asarray(scene.ambient, np.float64).tolist()}
    return header, arrays


def _render_seed(base: int, *parts) -> int:
    h = hashlib.blake2b(digest_size=4)
    for part in parts:
        h.update(np.ascontiguousarray(part, np.float64).tobytes())
    return (int.from_bytes(h.digest(), "little") + int(base)) % (2**31)


def _straight_srgb(rgba: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Cycles' premultiplied linear film inside ``mask`` as sRGB bytes, each
    pixel divided by its coverage (edge pixels get the object's own colour)."""
    out = np.zeros(mask.shape + (3,), np.uint8)
    inside = rgba[mask].astype(np.float64)  # only the mask's pixels: an object is often a few % of the frame
    alpha = inside[:, 3:4]
    out[mask] = linear_to_srgb8(np.where(alpha > 1e-6, inside[:, :3] / np.maximum(alpha, 1e-6), 0.0))
    return out


def _uncrop(out: dict, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The worker's colour and index, cut to ``out["box"]``, as whole frames."""
    x0, y0, x1, y1 = (int(v) for v in out["box"])
    rgba = np.zeros((height, width, 4), np.float32)
    index = np.zeros((height, width), np.int32)
    rgba[y0:y1, x0:x1] = out["rgba"]
    index[y0:y1, x0:x1] = out["index"]
    return rgba, index


def check_silhouette(index: np.ndarray, mask: np.ndarray, what: str) -> int:
    """Pixels where Cycles' silhouette (``index``) and the stored ``mask``
    disagree; an error beyond :data:`MAX_DISAGREEMENT`."""
    wrong = int(np.count_nonzero(index != mask))
    limit = MAX_DISAGREEMENT[0] + MAX_DISAGREEMENT[1] * int(np.count_nonzero(mask))
    if wrong > limit:
        raise PvnetDataError(f"cycles: Cycles' silhouette of {what} differs from the mask from the geometry in "
                             f"{wrong} pixels (at most {limit:.0f} expected): camera or pose differ between the "
                             "two passes; please report it with the spec")
    return wrong


class CyclesRenderer:
    """Colour by Cycles (a Blender process, started at the first colour
    render), labels by pyrender's geometry passes (``geometry``)."""

    def __init__(self, geometry, settings: dict):
        self.geometry = geometry  # a PyrenderRenderer: depth, masks, ids
        self.settings = dict(settings)
        self._meshes: dict = {}
        self._radius: dict[int, float] = {}
        self._sent: set[int] = set()
        self._scene_key = None
        self._proc = None
        self._answers = None
        self._log = None
        #: Pixels by which Cycles' silhouette differed from the mask, per
        #: instance of the last render (a test reads it).
        self.last_disagreement: list[int] = []
        self.last_index: np.ndarray | None = None

    # ---- the worker process ------------------------------------------------------------------------
    def _start(self) -> None:
        python = blender_python()
        read_fd, write_fd = os.pipe()
        self._log = tempfile.TemporaryFile()

        def child_setup():  # the worker dies with this process
            try:
                import ctypes

                ctypes.CDLL("libc.so.6").prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
            except OSError:
                pass

        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        try:
            self._proc = subprocess.Popen([str(python), str(_WORKER), str(write_fd)], stdin=subprocess.PIPE,
                                          stdout=self._log, stderr=self._log, pass_fds=(write_fd,),
                                          preexec_fn=child_setup, env=env)
        finally:
            os.close(write_fd)
        self._answers = os.fdopen(read_fd, "rb")
        ready = self._receive("starting Blender")[0]
        self.blender_version = ready.get("blender")
        self._call(_settings_header(self.settings))

    def _receive(self, what: str):
        try:
            header, arrays = read_message(self._answers)
        except ProtocolError:
            raise PvnetDataError(f"cycles: the Blender worker ({blender_python()}) stopped while {what}: "
                                 f"{self._log_tail()}") from None
        if "error" in header:
            raise PvnetDataError(f"cycles: Blender failed while {what}: {header['error'].strip().splitlines()[-1]}"
                                 f"\n{header['error']}")
        return header, arrays

    def _log_tail(self) -> str:
        if self._log is None:
            return ""
        self._log.seek(0)
        lines = [l for l in self._log.read().decode(errors="replace").splitlines() if not l.startswith(("Fra:", "Saved:"))]
        return "\n".join(lines[-15:]) or "(it printed nothing)"

    def _call(self, header: dict, arrays: dict | None = None):
        if self._proc is None:
            self._start()
        try:
            write_message(self._proc.stdin, header, arrays)
        except (BrokenPipeError, OSError):
            raise PvnetDataError(f"cycles: the Blender worker is gone: {self._log_tail()}") from None
        return self._receive(f"doing {header['op']!r}")

    # ---- the Renderer interface -----------------------------------------------------------------------
    def add_object(self, obj_id: int, mesh) -> None:
        self.geometry.add_object(obj_id, mesh)
        self._meshes[obj_id] = mesh
        center = np.asarray(mesh.bounds).mean(axis=0)
        self._radius[obj_id] = float(np.linalg.norm(np.asarray(mesh.vertices) - center, axis=1).max())
        self._sent.discard(obj_id)

    def _send_object(self, obj_id: int) -> None:
        import pyrender

        heads, arrays = _primitive_payload(pyrender.Mesh.from_trimesh(self._meshes[obj_id], smooth=True).primitives, "")
        self._call({"op": "object", "obj_id": int(obj_id), "primitives": heads}, arrays)
        self._sent.add(obj_id)

    def _camera(self, R, t, K, width, height, near, far) -> dict:
        return {"K": np.asarray(K, np.float64).tolist(), "width": int(width), "height": int(height),
                "R": np.asarray(R, np.float64).tolist(), "t": np.asarray(t, np.float64).reshape(3).tolist(),
                "near": float(near), "far": float(far)}

    def render(self, obj_id, R, t, K, width, height, lighting, material=None):
        geometry = self.geometry.render(obj_id, R, t, K, width, height, None)
        if lighting is None:
            return geometry
        if obj_id not in self._sent:
            self._send_object(obj_id)
        R = np.asarray(R, np.float64)
        t = np.asarray(t, np.float64).reshape(3)
        center = np.asarray(self._meshes[obj_id].bounds).mean(axis=0)
        z, radius = float((R @ center + t)[2]), self._radius[obj_id]
        lamps = [{"position": (R.T @ (np.asarray(l.position_cam, np.float64) - t)).tolist(),
                  "color": np.asarray(l.color, np.float64).tolist(), "power": 4.0 * np.pi * float(l.intensity),
                  "radius": self.settings["lamp_radius_m"]} for l in lighting.lights]
        header = {"op": "render", "obj_id": int(obj_id), "lights": lamps,
                  "ambient": np.asarray(lighting.ambient, np.float64).tolist(),
                  "camera": self._camera(R, t, K, width, height, max(1e-3, z - 1.5 * radius), z + 1.5 * radius + 1e-3),
                  "seed": _render_seed(self.settings["seed"], [obj_id, width, height], R, t, K)}
        if material is not None:
            header["material"] = {"color_scale": list(map(float, material.color_scale)),
                                  "roughness": material.roughness, "metallic": material.metallic}
        arrays = {}
        if lighting.environment is not None:
            header["environment_strength"] = float(lighting.environment_strength)
            arrays["environment"] = np.asarray(lighting.environment, np.uint8)
        rgba, index = _uncrop(self._call(header, arrays)[1], height, width)
        mask = geometry.depth > 0
        self.last_index = index
        self.last_disagreement = [check_silhouette(index == 1, mask, f"object {obj_id}")]
        return RenderResult(_straight_srgb(rgba, mask), geometry.depth)

    def _send_scene(self, scene) -> None:
        self._call(*scene_message(scene, self.settings["lamp_radius_m"]))
        self._scene_key = scene.key

    def render_scene(self, scene, R_cam_from_world, t_cam_from_world, K, width, height):
        labels = self.geometry.render_scene_labels(scene, R_cam_from_world, t_cam_from_world, K, width, height)
        if self._scene_key != scene.key:
            self._send_scene(scene)
        seed = _render_seed(self.settings["seed"], [hash_key(scene.key), width, height], R_cam_from_world,
                            t_cam_from_world, K)
        camera = self._camera(R_cam_from_world, t_cam_from_world, K, width, height, 0.01, 4.0 * scene.extent_m + 1.0)
        rgba, index = _uncrop(self._call({"op": "render_scene", "camera": camera, "seed": seed})[1], height, width)
        self.last_index = index
        self.last_disagreement = [check_silhouette(index == j + 1, labels.ids == j + 1, f"scene instance {j}")
                                  for j in range(len(scene.objects))]
        labels.rgb = _straight_srgb(rgba, labels.depth > 0)
        return labels

    def close(self) -> None:
        self.geometry.close()
        if self._proc is not None:
            try:
                write_message(self._proc.stdin, {"op": "close"})
                self._proc.stdin.close()
                self._proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired, ValueError):
                self._proc.kill()
            self._answers.close()
            self._log.close()
            self._proc = None
        self._sent.clear()  # a Blender started after this has none of them
        self._scene_key = None


def hash_key(key) -> float:
    """A scene key (a tuple of ints and strings) as a number for the seed digest."""
    return float(int.from_bytes(hashlib.blake2b(repr(key).encode(), digest_size=6).digest(), "little"))
