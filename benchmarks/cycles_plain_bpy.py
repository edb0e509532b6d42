"""The baseline of ``benchmarks/cycles_throughput.py``: a plain bpy loop, the
per-image work that a BlenderProc user pays, run with Blender's own Python
(``$PVNET_DATA_BLENDER_PYTHON``, bpy 5.0.1, numpy < 2), never with the
project's.

It knows nothing of pvnet-data: the mesh comes from its OBJ file through
Blender's OBJ importer (``bpy.ops.wm.obj_import``, as ``bproc.loader.load_obj``
does), once; then, for each image, it sets the camera from an OpenCV K and
pose, the point lamps, the world's colour and the seed, renders with
``bpy.ops.render.render(write_still=True)`` to a file and reads the file back
into numpy (OpenImageIO, the one the bpy wheel ships). The Cycles settings are
what the benchmark sends: the backend's own ``init`` request
(``renderers/cycles_messages.py``: the spec's ``cycles:`` fields; it applies
samples, light paths, threads, film filter and lamp radius, no denoiser, no
adaptive sampling, no light tree, transparent film, persistent data as
``bproc.renderer`` sets it), and the views are the backend's requests too. Files go to ``/dev/shm``, as BlenderProc's
temporary folder on Linux.

Requests are JSON lines on stdin; each answer is one JSON line on the
process's original stdout, which is kept apart from what Blender prints
(moved to stderr). Ops:

``init``     Cycles settings and the output (``png``: 8-bit RGBA, BlenderProc's
             default colour output; ``exr``: a float multilayer EXR with the
             colour, object index and depth passes, as with BlenderProc's
             depth and segmentation outputs).
``object``   Import an OBJ file (kept at its own coordinates: the object frame
             is Blender's world), and give its principled BSDFs a roughness
             and metallic.
``scene``    Replace what is shown by a placed scene built from arrays in an
             ``.npz`` file (objects, the room's surfaces, spot and sun lamps).
``render``   Render a list of views of what is shown: per image the seconds in
             all, in set-up, in ``bpy.ops.render.render`` (and within it Cycles'
             sync before the first sample, the path tracing from the first to
             the last sample, and the file's write, from Blender's
             ``render_stats`` handler) and in reading back.
``close``    Exit.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time

import numpy as np


def _rss_mib() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


class Plain:
    def __init__(self):
        import bpy

        self.bpy = bpy
        site = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(bpy.__file__)))),
                            "python", "lib", f"python{sys.version_info[0]}.{sys.version_info[1]}", "site-packages")
        if site not in sys.path:
            sys.path.append(site)
        import OpenImageIO

        self.oiio = OpenImageIO
        bpy.ops.wm.read_factory_settings(use_empty=True)
        self.scene = bpy.context.scene
        self.lamps: list = []
        self.shown: list = []  # the objects, lamps, meshes, materials and images of what is shown
        self.format = "png"
        self.path = ""
        self.lamp_radius = 0.0

    # ---- set-up, once ----------------------------------------------------------------------------
    def init(self, h: dict) -> None:
        bpy, s = self.bpy, self.scene
        s.render.engine = "CYCLES"
        c = s.cycles
        c.device = "CPU"
        c.samples = int(h["samples"])
        c.use_adaptive_sampling = False
        c.use_denoising = False
        c.use_animated_seed = False
        c.use_light_tree = bool(h.get("light_tree", False))
        for key in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                    "transparent_max_bounces"):
            setattr(c, key, int(h[key]))
        c.filter_width = float(h["filter_width"])
        c.pixel_filter_type = "BLACKMAN_HARRIS"
        s.render.threads_mode = "FIXED"
        s.render.threads = int(h["threads"])
        self.lamp_radius = float(h["lamp_radius_m"])
        s.render.use_persistent_data = bool(h.get("persistent", True))
        s.render.film_transparent = True
        s.render.resolution_percentage = 100
        s.view_settings.view_transform = "Standard"
        s.view_settings.look = "None"
        self.format = h.get("output", "png")
        im = s.render.image_settings
        if self.format == "png":
            im.file_format = "PNG"
            im.color_mode = "RGBA"
            im.color_depth = "8"
            im.compression = 15  # Blender's default
        else:
            s.view_layers[0].use_pass_object_index = True
            s.view_layers[0].use_pass_z = True
            im.media_type = "MULTI_LAYER_IMAGE"
            im.file_format = "OPEN_EXR_MULTILAYER"
            im.color_depth = "32"
            im.exr_codec = "NONE"
            im.use_exr_interleave = True
        s.render.use_file_extension = False
        self.path = os.path.join("/dev/shm" if os.path.isdir("/dev/shm") else "/tmp",
                                 f"plain-bpy-{os.getpid()}.{self.format}")
        s.render.filepath = self.path
        cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
        s.collection.objects.link(cam)
        s.camera = cam
        self.cam = cam
        world = bpy.data.worlds.new("world")
        world.use_nodes = True
        s.world = world
        self.background = world.node_tree.nodes["Background"]
        self.marks = {}
        bpy.app.handlers.render_stats.append(self._stats)  # after read_factory_settings, which clears them

    def _stats(self, *args) -> None:
        """Blender's render statistics: the first and the last sample of a render."""
        text = next((a for a in args if isinstance(a, str)), "")
        if "| Sample " in text and "pt_start" not in self.marks:
            self.marks["pt_start"] = time.perf_counter()
        if "| Finished" in text:
            self.marks["pt_end"] = time.perf_counter()

    def _clear(self) -> None:
        data = self.bpy.data
        for kind, block in self.shown:
            getattr(data, kind).remove(block)
        self.shown = []
        for ob in self.lamps:
            light = ob.data
            data.objects.remove(ob)
            data.lights.remove(light)
        self.lamps = []

    def add_object(self, h: dict) -> None:
        bpy = self.bpy
        self._clear()
        before = set(bpy.data.objects)
        bpy.ops.wm.obj_import(filepath=h["path"], forward_axis="Y", up_axis="Z")  # no axis change
        for ob in set(bpy.data.objects) - before:
            ob.pass_index = 1
            self.shown.append(("objects", ob))
            for mat in ob.data.materials:
                bsdf = mat.node_tree.nodes.get("Principled BSDF")
                if bsdf is not None:
                    bsdf.inputs["Roughness"].default_value = float(h["roughness"])
                    bsdf.inputs["Metallic"].default_value = float(h["metallic"])

    # ---- a placed scene, from arrays ---------------------------------------------------------------
    def _mesh(self, name, a, key, smooth=True):
        bpy = self.bpy
        v = a[key + "positions"].astype(np.float32).reshape(-1, 3)
        f = a[key + "indices"].astype(np.int32).reshape(-1, 3)
        me = bpy.data.meshes.new(name)
        me.vertices.add(len(v))
        me.vertices.foreach_set("co", v.ravel())
        me.loops.add(3 * len(f))
        me.loops.foreach_set("vertex_index", f.ravel())
        me.polygons.add(len(f))
        me.polygons.foreach_set("loop_start", np.arange(0, 3 * len(f), 3, dtype=np.int32))
        if key + "uv" in a:
            layer = me.uv_layers.new(name="uv")
            layer.data.foreach_set("uv", a[key + "uv"].astype(np.float32).reshape(-1, 2)[f.ravel()].ravel())
        me.update(calc_edges=True)
        me.polygons.foreach_set("use_smooth", np.full(len(f), smooth, bool))
        self.shown.append(("meshes", me))
        return me

    def _image(self, name, pixels):
        h, w = pixels.shape[:2]
        img = self.bpy.data.images.new(name, w, h, alpha=True)
        rgba = np.ones((h, w, 4), np.float32)
        rgba[..., :3] = pixels[::-1, :, :3].astype(np.float32) / 255.0
        img.pixels.foreach_set(rgba.ravel())
        img.pack()
        self.shown.append(("images", img))
        return img

    def _material(self, name, base, roughness, metallic, image=None, glow=None):
        mat = self.bpy.data.materials.new(name)
        mat.use_nodes = True
        nt = mat.node_tree
        if glow is not None:
            out = nt.nodes["Material Output"]
            em = nt.nodes.new("ShaderNodeEmission")
            em.inputs["Color"].default_value = (*glow, 1.0)
            nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
        else:
            bsdf = nt.nodes["Principled BSDF"]
            bsdf.inputs["Base Color"].default_value = (*base, 1.0)
            bsdf.inputs["Roughness"].default_value = float(roughness)
            bsdf.inputs["Metallic"].default_value = float(metallic)
            if image is not None:
                tex = nt.nodes.new("ShaderNodeTexImage")
                tex.image = image
                mix = nt.nodes.new("ShaderNodeMix")
                mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
                mix.inputs["Factor"].default_value = 1.0
                mix.inputs["A"].default_value = (*base, 1.0)
                nt.links.new(tex.outputs["Color"], mix.inputs["B"])
                nt.links.new(mix.outputs["Result"], bsdf.inputs["Base Color"])
        self.shown.append(("materials", mat))
        return mat

    def _object(self, name, me, mat, matrix, pass_index):
        from mathutils import Matrix

        me.materials.append(mat)
        ob = self.bpy.data.objects.new(name, me)
        ob.pass_index = pass_index
        ob.matrix_world = Matrix(np.asarray(matrix, np.float64).reshape(4, 4).tolist())
        self.scene.collection.objects.link(ob)
        self.shown.append(("objects", ob))
        return ob

    def set_scene(self, h: dict) -> None:
        self._clear()
        a = dict(np.load(h["npz"], allow_pickle=False))
        for j, obj in enumerate(h["objects"]):
            for k, p in enumerate(obj["primitives"]):
                key = f"o{j}_p{k}_"
                image = self._image(f"o{j}_{k}", a[key + "texture"]) if key + "texture" in a else None
                me = self._mesh(f"o{j}_{k}", a, key)
                mat = self._material(f"o{j}_{k}", p["base_color"], p["roughness"], p["metallic"], image)
                self._object(f"o{j}_{k}", me, mat, obj["T_world_from_obj"], j + 1)
        for s, surface in enumerate(h["surfaces"]):
            key = f"s{s}_"
            me = self._mesh(f"s{s}", a, key, smooth=False)
            if surface["emissive"]:
                mat = self._material(f"s{s}", None, 0, 0, glow=surface["glow"])
            else:
                m = surface["material"]
                mat = self._material(f"s{s}", m["base_color"], m["roughness"], m["metallic"],
                                     self._image(f"s{s}", a[key + "texture"]))
            ob = self._object(f"s{s}", me, mat, np.eye(4), 0)
            ob.visible_shadow = False  # as the backend's room (renderers/cycles_worker.py)
        from mathutils import Matrix

        for k, light in enumerate(h["lights"]):
            kind = "SUN" if light["kind"] == "directional" else "SPOT"
            data = self.bpy.data.lights.new(f"lamp{k}", kind)
            ob = self.bpy.data.objects.new(f"lamp{k}", data)
            ob.visible_camera = False
            ob.matrix_world = Matrix(np.asarray(light["T_world_from_light"], np.float64).tolist())
            data.color = tuple(light["color"])
            data.energy = float(light["power"])  # W (a sun's: lux), as the backend's request says
            if kind == "SUN":
                data.angle = math.radians(1.0)
            else:
                data.spot_size, data.spot_blend = 2.0 * float(light["cone_rad"]), 0.2
                data.shadow_soft_size = self.lamp_radius
            self.scene.collection.objects.link(ob)
            self.lamps.append(ob)
        self.background.inputs["Color"].default_value = (*h["ambient"], 1.0)
        self.background.inputs["Strength"].default_value = 1.0

    # ---- per image ------------------------------------------------------------------------------------
    def _camera(self, cam: dict) -> None:
        """An OpenCV camera as Blender's: pixel i's centre is at i in OpenCV and
        at i + 0.5 in Blender (docs/design/cycles.md)."""
        from mathutils import Matrix

        K = np.asarray(cam["K"], np.float64)
        W, H = int(cam["width"]), int(cam["height"])
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        r = self.scene.render
        r.resolution_x, r.resolution_y = W, H
        r.pixel_aspect_x, r.pixel_aspect_y = (fy / fx, 1.0) if fy >= fx else (1.0, fx / fy)
        ycor = r.pixel_aspect_y / r.pixel_aspect_x
        c = self.cam.data
        c.sensor_fit, c.sensor_width = "HORIZONTAL", 36.0
        c.lens = fx * 36.0 / W
        c.shift_x = ((W - 1) / 2.0 - cx) / W
        c.shift_y = (cy - (H - 1) / 2.0) * ycor / W
        c.clip_start, c.clip_end = float(cam["near"]), float(cam["far"])
        R = np.asarray(cam["R"], np.float64)
        t = np.asarray(cam["t"], np.float64).reshape(3)
        M = np.eye(4)
        M[:3, :3] = R.T @ np.diag([1.0, -1.0, -1.0])
        M[:3, 3] = -R.T @ t
        self.cam.matrix_world = Matrix(M.tolist())

    def _point_lamps(self, lamps: list) -> None:
        bpy = self.bpy
        while len(self.lamps) < len(lamps):
            data = bpy.data.lights.new(f"lamp{len(self.lamps)}", "POINT")
            ob = bpy.data.objects.new(data.name, data)
            ob.visible_camera = False
            self.scene.collection.objects.link(ob)
            self.lamps.append(ob)
        for k, ob in enumerate(self.lamps):
            ob.hide_render = k >= len(lamps)
            if k < len(lamps):
                lamp = lamps[k]
                ob.location = tuple(lamp["position"])
                ob.data.color = tuple(lamp["color"])
                ob.data.energy = float(lamp["power"])
                ob.data.shadow_soft_size = self.lamp_radius

    def _read_back(self) -> np.ndarray:
        inp = self.oiio.ImageInput.open(self.path)
        spec = inp.spec()
        pixels = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, "uint8" if self.format == "png" else "float"))
        inp.close()
        os.remove(self.path)  # as the backend's worker: nothing left in /dev/shm
        return pixels.reshape(spec.height, spec.width, spec.nchannels)

    def render(self, h: dict) -> dict:
        times = []
        for job in h["jobs"]:
            t0 = time.perf_counter()
            self._camera(job["camera"])
            if "lights" in job:
                self._point_lamps(job["lights"])
                self.background.inputs["Color"].default_value = (*job["ambient"], 1.0)
                self.background.inputs["Strength"].default_value = 1.0
            self.scene.cycles.seed = int(job["seed"])
            self.marks.clear()
            t1 = time.perf_counter()
            self.bpy.ops.render.render(write_still=True)
            t2 = time.perf_counter()
            pixels = self._read_back()
            t3 = time.perf_counter()
            if job.get("dump"):  # for the benchmark's check that both drew the same image (not timed)
                np.save(job["dump"], pixels)
            pt_start, pt_end = self.marks.get("pt_start", float("nan")), self.marks.get("pt_end", float("nan"))
            times.append({"s": t3 - t0, "setup_s": t1 - t0, "render_s": t2 - t1, "sync_s": pt_start - t1,
                          "trace_s": pt_end - pt_start, "write_s": t2 - pt_end, "read_s": t3 - t2})
        return {"images": times, "rss_mib": _rss_mib()}


def main() -> int:
    answers = os.fdopen(os.dup(1), "w", buffering=1)
    sys.stdout.flush()
    os.dup2(2, 1)  # what Blender prints goes to stderr
    t0 = time.perf_counter()
    plain = Plain()
    answers.write(json.dumps({"ready": True, "blender": plain.bpy.app.version_string,
                              "start_s": time.perf_counter() - t0, "rss_mib": _rss_mib()}) + "\n")
    for line in sys.stdin:
        h = json.loads(line)
        op = h["op"]
        t0 = time.perf_counter()
        try:
            out = {}
            if op == "close":
                answers.write(json.dumps({"ok": True}) + "\n")
                return 0
            if op == "init":
                plain.init(h)
            elif op == "object":
                plain.add_object(h)
            elif op == "scene":
                plain.set_scene(h)
            elif op == "render":
                out = plain.render(h)
            else:
                raise ValueError(f"unknown op {op!r}")
            answers.write(json.dumps({"ok": True, "s": time.perf_counter() - t0, "rss_mib": _rss_mib(), **out}) + "\n")
        except Exception as exc:  # answered, so that the benchmark can say what failed
            import traceback

            answers.write(json.dumps({"error": f"{exc!r}", "traceback": traceback.format_exc()}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
