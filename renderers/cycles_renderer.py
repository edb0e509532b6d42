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
it draws (object, pose, K, size: :func:`renderers.cycles_messages.object_seed`),
so it is the same on any worker; Cycles on a
CPU with a fixed seed gives the same bytes (denoising off). Threads do not
change the result. The seed is not enough: Cycles' noise also depends on the
order of its objects and lights, so the worker builds Cycles' scene afresh for
every render but a further view of the scene it drew just before
(:class:`renderers.cycles_worker.Film`): what a sample looks like
does not depend on what its Blender process drew before.

**What it translates.** The render values (:mod:`pvnet_data.generation.renderer`,
``.scene``, ``.materials``) become the worker's requests, one builder each
(:mod:`renderers.cycles_messages`); the values bring what is derived from them:
the materials applied, the camera's K and depth range, the lamps' power in
watts (4 pi cd, the same radiance for a diffuse surface as pyrender's candela;
a directional light's lux is Blender's sun strength). The ambient light is the
world's colour. So a spec looks alike under both backends, and Cycles adds
soft shadows, interreflection and the environment light.
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from pvnet_data.errors import PvnetDataError
from pvnet_data.generation.renderer import Camera, ObjectExtent, RenderResult, object_lamps
from pvnet_data.spec.cycles import CyclesSpec

from .colour import linear_to_srgb8
from .cycles_env import blender_python
from .cycles_messages import (CLOSE, init_message, object_message, object_seed, own_factors, render_message,
                              render_scene_message, scene_message, scene_seed)
from .cycles_protocol import ProtocolError, read_message, write_message

__all__ = ["BlenderProcess", "CyclesRenderer", "MAX_DISAGREEMENT", "check_silhouette"]

#: The most pixels Cycles' silhouette of an instance may differ from the
#: stored mask in: this many, plus 1 % of the mask's area (both are sampled at
#: pixel centres; a few boundary pixels may round differently).
MAX_DISAGREEMENT = (4, 0.01)

WORKER = Path(__file__).resolve().with_name("cycles_worker.py")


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


def _die_with_parent() -> None:
    """In the child, before it runs: it gets SIGKILL when this process dies."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class BlenderProcess:
    """The Blender worker process (``script``, :data:`WORKER` by default, run
    by Blender's Python): started at the first :meth:`call`, initialised with
    ``settings`` (:func:`~renderers.cycles_messages.init_message`)."""

    def __init__(self, settings: CyclesSpec, script: Path = WORKER):
        self.settings = settings
        self.script = Path(script)
        self.proc = None
        self.blender_version = None
        self._answers = None
        self._log = None
        self._pending = False  #: a request sent whose answer was not read (a call interrupted)

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def _start(self) -> None:
        read_fd, write_fd = os.pipe()
        self._log = tempfile.TemporaryFile()
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        try:
            self.proc = subprocess.Popen([str(blender_python()), str(self.script), str(write_fd)],
                                         stdin=subprocess.PIPE, stdout=self._log, stderr=self._log,
                                         pass_fds=(write_fd,), preexec_fn=_die_with_parent, env=env)
        finally:
            os.close(write_fd)
        self._answers = os.fdopen(read_fd, "rb")
        self.blender_version = self._receive("starting Blender")[0].get("blender")
        self.call(*init_message(self.settings))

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

    def call(self, header: dict, arrays: dict | None = None):
        """Send one request (starting the worker first if it is not running); its answer."""
        if self.proc is None:
            self._start()
        self._pending = True
        try:
            write_message(self.proc.stdin, header, arrays)
        except (BrokenPipeError, OSError):
            raise PvnetDataError(f"cycles: the Blender worker is gone: {self._log_tail()}") from None
        answer = self._receive(f"doing {header['op']!r}")
        self._pending = False
        return answer

    def close(self) -> None:
        if self.proc is None:
            return
        try:
            if self._pending:  # a call cut short (Ctrl-C, a dead worker): its answer is never read, so no wait for it
                raise OSError("a request is still open")
            write_message(self.proc.stdin, CLOSE)
            self.proc.stdin.close()
            self.proc.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired, ValueError):
            self.proc.kill()
            self.proc.wait()
        self._answers.close()
        self._log.close()
        self.proc = None


class CyclesRenderer:
    """Colour by Cycles (a Blender process, started at the first colour
    render), labels by pyrender's geometry passes (``geometry``); ``settings``
    the spec's ``cycles:`` (``threads`` a count, or 0: Blender's own choice)."""

    def __init__(self, geometry, settings: CyclesSpec, script: Path = WORKER):
        self.geometry = geometry  # a PyrenderRenderer: depth, masks, ids
        self.settings = settings
        self.process = BlenderProcess(settings, script)
        self._meshes: dict = {}
        self._extents: dict[int, ObjectExtent] = {}
        self._own: dict[int, list] = {}  # obj_id -> its primitives' own Factors, as pyrender reads the mesh
        self._sent: set[int] = set()  # the objects the worker holds
        self._scene_key = None
        #: Pixels by which Cycles' silhouette differed from the mask, per
        #: instance of the last render (a test reads it).
        self.last_disagreement: list[int] = []
        self.last_index: np.ndarray | None = None

    @property
    def blender_version(self) -> str | None:
        return self.process.blender_version

    # ---- the requests, as the builders make them (a benchmark sends them to a plain bpy loop too) -------------
    def object_camera(self, obj_id: int, R, t, K, width: int, height: int) -> Camera:
        """The camera of an object render: exactly K, the depth range of the object's extent."""
        R = np.asarray(R, np.float64)
        t = np.asarray(t, np.float64).reshape(3)
        return Camera.of(K, width, height, R, t, self._extents[obj_id].clip_range(R, t))

    def render_request(self, obj_id: int, camera: Camera, lighting, material=None) -> tuple[dict, dict]:
        """The worker's ``render`` request of object ``obj_id`` seen by ``camera``."""
        if obj_id not in self._own:
            self._own[obj_id] = own_factors(self._meshes[obj_id])
        return render_message(obj_id, camera, object_lamps(lighting, camera.R, camera.t), lighting,
                              object_seed(self.settings, obj_id, camera), self._own[obj_id], material)

    def scene_view_request(self, scene, R_cam_from_world, t_cam_from_world, K, width: int,
                           height: int) -> tuple[dict, dict]:
        """The worker's ``render_scene`` request of a view of ``scene``."""
        camera = Camera.of(K, width, height, R_cam_from_world, t_cam_from_world, scene.clip_range)
        return render_scene_message(camera, scene_seed(self.settings, scene, camera))

    # ---- the Renderer interface -----------------------------------------------------------------------
    def add_object(self, obj_id: int, mesh) -> None:
        self.geometry.add_object(obj_id, mesh)
        self._meshes[obj_id] = mesh
        self._extents[obj_id] = ObjectExtent.of(mesh)
        self._own.pop(obj_id, None)
        self._sent.discard(obj_id)

    def render(self, obj_id, R, t, K, width, height, lighting, material=None):
        geometry = self.geometry.render(obj_id, R, t, K, width, height, None)
        if lighting is None:
            return geometry
        if obj_id not in self._sent:
            self.process.call(*object_message(obj_id, self._meshes[obj_id]))
            self._sent.add(obj_id)
        request = self.render_request(obj_id, self.object_camera(obj_id, R, t, K, width, height), lighting, material)
        rgba, index = _uncrop(self.process.call(*request)[1], height, width)
        mask = geometry.depth > 0
        self.last_index = index
        self.last_disagreement = [check_silhouette(index == 1, mask, f"object {obj_id}")]
        return RenderResult(_straight_srgb(rgba, mask), geometry.depth)

    def render_scene(self, scene, R_cam_from_world, t_cam_from_world, K, width, height):
        labels = self.geometry.render_scene_labels(scene, R_cam_from_world, t_cam_from_world, K, width, height)
        if self._scene_key != scene.key:
            self.process.call(*scene_message(scene))
            self._scene_key = scene.key
        request = self.scene_view_request(scene, R_cam_from_world, t_cam_from_world, K, width, height)
        rgba, index = _uncrop(self.process.call(*request)[1], height, width)
        self.last_index = index
        self.last_disagreement = [check_silhouette(index == j + 1, labels.ids == j + 1, f"scene instance {j}")
                                  for j in range(len(scene.objects))]
        labels.rgb = _straight_srgb(rgba, labels.depth > 0)
        return labels

    def render_scene_silhouette(self, scene, j, R, t, K, width, height):
        """Whole silhouettes are geometry: pyrender's, in the context of the scene's labels."""
        return self.geometry.render_scene_silhouette(scene, j, R, t, K, width, height)

    def close(self) -> None:
        self.geometry.close()
        self.process.close()
        self._sent.clear()  # a Blender started after this holds none of them
        self._scene_key = None
