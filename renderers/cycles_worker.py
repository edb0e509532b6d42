"""The Blender side of the Cycles backend: a process that renders with bpy.

Run by :class:`renderers.cycles_renderer.CyclesRenderer` with the Python of
Blender's own environment (``bpy`` 5.0.1 and numpy < 2, see
``docs/design/cycles.md``): ``python cycles_worker.py FD`` reads requests from
stdin and writes each answer to file descriptor FD, a pipe of its own, so that
what Blender prints (``Fra:``, ``Saved:``) never mixes with the answers; its
own stdout goes to stderr. It imports nothing of pvnet-data but
:mod:`cycles_protocol` (beside it), and knows nothing of specs: it gets
geometry, materials, lights and an OpenCV camera, all in metres, and answers
colour (linear, straight from Cycles' film) and the object-index pass, cut to
the box of what was drawn (``box``: x0, y0, x1, y1).

Requests (``op`` in the header):

``init``
    Cycles settings: samples, denoise, light paths, threads, device, film filter.
``object``
    A mesh to keep by id for ``render``: its primitives as pyrender made them
    (positions, normals, indices, texture coordinates, vertex colours, base
    colour texture and factor, roughness, metallic).
``render``
    One kept object at the origin (the object frame is Blender's world) seen
    by a camera at ``T_cam_from_obj``, lit by point lamps, an ambient world
    colour and, when given, an environment image.
``scene``
    Replace the placed scene: objects with poses and pass indices, the room's
    surfaces, spot and sun lamps, ambient.
``render_scene``
    The placed scene from a camera at ``T_cam_from_world``.
``close``
    Exit.

The camera is exactly the OpenCV K: see :func:`renderers.cycles_bpy.set_camera` and the derivation
in ``docs/design/cycles.md``.
"""

from __future__ import annotations

import math
import os
import sys
import traceback

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cycles_bpy as B  # noqa: E402
from cycles_protocol import read_message, write_message  # noqa: E402


def _quiet_stdout() -> None:
    """Blender prints progress to fd 1: send it to stderr (which the caller keeps)."""
    sys.stdout.flush()
    os.dup2(2, 1)


class Worker:
    def __init__(self):
        import bpy

        self.bpy = bpy
        site = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(bpy.__file__)))),
                            "python", "lib", f"python{sys.version_info[0]}.{sys.version_info[1]}", "site-packages")
        if site not in sys.path:
            sys.path.append(site)  # the OpenImageIO that the bpy wheel ships, to read the EXR back
        import OpenImageIO

        self.oiio = OpenImageIO
        self.exr = os.path.join("/dev/shm" if os.path.isdir("/dev/shm") else os.environ.get("TMPDIR", "/tmp"),
                                f"pvnet-data-cycles-{os.getpid()}.exr")
        bpy.ops.wm.read_factory_settings(use_empty=True)
        self.scene = bpy.context.scene
        self.objects: dict[int, list] = {}  # obj_id -> [(blender object, material nodes)]
        self.placed: list = []  # the placed scene's Blender objects, lights, meshes, materials, images
        self.placed_key = None
        self.kept = None  # the scene whose views Cycles' persistent data now holds (see _render)
        self.env_image = None
        self.lamps: list = []  # the object renders' point lamps, in the order they were made
        self._collections()
        self._camera()
        self._worlds()

    # ---- set-up -----------------------------------------------------------------------------------
    def _collections(self) -> None:
        bpy = self.bpy
        self.coll = {}
        for name in ("objects", "object_lights", "placed"):
            c = bpy.data.collections.new(name)
            self.scene.collection.children.link(c)
            self.coll[name] = c

    def _show(self, *names: str) -> None:
        for child in self.bpy.context.view_layer.layer_collection.children:
            child.exclude = child.name not in names

    def _camera(self) -> None:
        bpy = self.bpy
        cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
        self.scene.collection.objects.link(cam)
        self.scene.camera = cam
        self.cam = cam

    def _worlds(self) -> None:
        bpy = self.bpy
        plain = bpy.data.worlds.new("ambient")
        plain.use_nodes = True
        self.ambient_node = plain.node_tree.nodes["Background"]
        env = bpy.data.worlds.new("environment")
        env.use_nodes = True
        # The photo's importance map, made anew for every render (every render has its photo): Cycles'
        # automatic size took 6.5 s of a 64 x 48 render (measured: 4096 wide, it seems); 512 texels round the
        # world are finer than a 640-pixel photo spread over 360 degrees, and take 0.15 s.
        env.cycles.sampling_method = "MANUAL"
        env.cycles.sample_map_resolution = 512
        nt = env.node_tree
        out = B.output_only(nt, "World Output")
        self.env_ambient = nt.nodes.new("ShaderNodeBackground")
        self.env_light = nt.nodes.new("ShaderNodeBackground")
        self.env_texture = nt.nodes.new("ShaderNodeTexEnvironment")
        add = nt.nodes.new("ShaderNodeAddShader")
        nt.links.new(self.env_texture.outputs["Color"], self.env_light.inputs["Color"])
        nt.links.new(self.env_ambient.outputs["Background"], add.inputs[0])
        nt.links.new(self.env_light.outputs["Background"], add.inputs[1])
        nt.links.new(add.outputs["Shader"], out.inputs[0])
        self.worlds = {"ambient": plain, "environment": env}
        self.scene.world = plain

    def init(self, h: dict) -> None:
        bpy = self.bpy
        s = self.scene
        s.render.engine = "CYCLES"
        c = s.cycles
        c.samples = int(h["samples"])
        c.use_adaptive_sampling = False
        c.use_denoising = bool(h["denoise"])
        c.use_animated_seed = False
        c.use_light_tree = False  # a few lamps: the tree costs more than it saves (30 % of a room's view)
        c.max_bounces = int(h["max_bounces"])
        c.diffuse_bounces = int(h["diffuse_bounces"])
        c.glossy_bounces = int(h["glossy_bounces"])
        c.transmission_bounces = int(h["transmission_bounces"])
        c.transparent_max_bounces = int(h["transparent_max_bounces"])
        c.filter_width = float(h["filter_width"])
        c.pixel_filter_type = "BLACKMAN_HARRIS"
        device = h["device"]
        if device == "CPU":
            c.device = "CPU"
        else:  # CUDA or OPTIX: every such device Blender finds
            prefs = bpy.context.preferences.addons["cycles"].preferences
            prefs.compute_device_type = device
            prefs.get_devices()
            found = [d for d in prefs.devices if d.type == device]
            if not found:
                raise RuntimeError(f"cycles.device {device}: Blender finds no {device} device "
                                   f"(it sees: {', '.join(d.type for d in prefs.devices) or 'none'})")
            for d in prefs.devices:
                d.use = d.type == device
            c.device = "GPU"
        threads = int(h["threads"])
        s.render.threads_mode = "FIXED" if threads > 0 else "AUTO"
        if threads > 0:
            s.render.threads = threads
        s.render.use_persistent_data = False  # kept only between the views of one scene: see _render
        s.render.film_transparent = True
        s.render.use_file_extension = False
        s.view_settings.view_transform = "Standard"
        s.view_settings.look = "None"
        vl = s.view_layers[0]
        vl.use_pass_object_index = True
        im = s.render.image_settings
        im.media_type = "MULTI_LAYER_IMAGE"
        im.file_format = "OPEN_EXR_MULTILAYER"
        im.color_depth = "32"
        im.exr_codec = "NONE"
        im.use_exr_interleave = True  # a pixel aspect other than 1 (fx != fy) needs it
        s.render.filepath = self.exr

    # ---- meshes and materials -----------------------------------------------------------------------
    def _primitives(self, name: str, h: dict, a: dict, collection, pass_index: int, matrix=None) -> list:
        made = []
        for k, p in enumerate(h["primitives"]):
            key = f"p{k}_"
            texture = B.image(self.bpy, f"{name}_{k}_tex", a[key + "texture"]) if key + "texture" in a else None
            me = B.mesh(self.bpy, f"{name}_{k}", a[key + "positions"], a[key + "indices"], a.get(key + "normals"),
                            a.get(key + "uv"), a.get(key + "color"))
            mat, nodes = B.principled_material(self.bpy, f"{name}_{k}", p, texture, key + "color" in a)
            me.materials.append(mat)
            ob = self.bpy.data.objects.new(f"{name}_{k}", me)
            ob.pass_index = pass_index
            if matrix is not None:
                ob.matrix_world = B.matrix(matrix)
            collection.objects.link(ob)
            made.append((ob, nodes, me, mat, texture))
        return made

    def _remove(self, made: list) -> None:
        data = self.bpy.data
        for ob, _, me, mat, texture in made:
            data.objects.remove(ob)
            data.meshes.remove(me)
            data.materials.remove(mat)
            if texture is not None:
                data.images.remove(texture)

    def add_object(self, h: dict, a: dict) -> None:
        oid = int(h["obj_id"])
        if oid in self.objects:
            self._remove(self.objects.pop(oid))
        self.objects[oid] = self._primitives(f"obj{oid}", h, a, self.coll["objects"], 1)

    @staticmethod
    def _set_material(made: list, material: dict | None) -> None:
        for _, n, *_ in made:
            if material is None:
                rgb, rough, metal = n["base"], n["roughness"], n["metallic"]
            else:
                rgb = np.clip(n["base"] * np.asarray(material["color_scale"], np.float64), 0.0, 1.0)
                rough = n["roughness"] if material.get("roughness") is None else material["roughness"]
                metal = n["metallic"] if material.get("metallic") is None else material["metallic"]
            n["factor"].outputs[0].default_value = (*rgb, 1.0)
            n["bsdf"].inputs["Roughness"].default_value = float(rough)
            n["bsdf"].inputs["Metallic"].default_value = float(metal)

    # ---- lights, world, camera ----------------------------------------------------------------------
    def _lamp(self, name: str, kind: str, collection):
        bpy = self.bpy
        light = bpy.data.lights.new(name, kind)
        ob = bpy.data.objects.new(name, light)
        ob.visible_camera = False
        collection.objects.link(ob)
        return ob

    def _object_lights(self, lights: list) -> None:
        while len(self.lamps) < len(lights):
            self.lamps.append(self._lamp(f"lamp{len(self.lamps)}", "POINT", self.coll["object_lights"]))
        for k, ob in enumerate(self.lamps):  # the first len(lights) lamps, in the order they were linked
            ob.hide_render = k >= len(lights)
            if k < len(lights):
                lamp = lights[k]
                ob.location = tuple(lamp["position"])
                ob.data.color = tuple(lamp["color"])
                ob.data.energy = float(lamp["power"])
                ob.data.shadow_soft_size = float(lamp["radius"])

    def _world(self, ambient, strength: float = 0.0, image=None) -> None:
        if image is None:
            self.scene.world = self.worlds["ambient"]
            self.ambient_node.inputs["Color"].default_value = (*ambient, 1.0)
            self.ambient_node.inputs["Strength"].default_value = 1.0
            return
        self.scene.world = self.worlds["environment"]
        self.env_ambient.inputs["Color"].default_value = (*ambient, 1.0)
        self.env_light.inputs["Strength"].default_value = float(strength)
        h, w = image.shape[:2]
        if self.env_image is None or tuple(self.env_image.size) != (w, h):
            if self.env_image is not None:
                self.bpy.data.images.remove(self.env_image)
            self.env_image = self.bpy.data.images.new("environment", w, h, alpha=True)
        rgba = np.ones((h, w, 4), np.float32)
        rgba[..., :3] = image[::-1, :, :3].astype(np.float32) / 255.0
        self.env_image.pixels.foreach_set(rgba.ravel())
        self.env_image.update()
        self.env_texture.image = self.env_image

    # ---- rendering -------------------------------------------------------------------------------
    def _render(self, seed: int, keep=None) -> dict:
        """Render with Cycles and read the film back. Cycles' noise depends on the order of the objects and
        lights in its arrays (it picks the light a sample goes to by its place in them), and with persistent
        data Cycles keeps those arrays from render to render, dropping what left and appending what came: the
        order, and so the noise, would depend on what this process drew before. So Cycles builds its scene
        afresh from Blender's, in Blender's order, for every render but a further view of the scene ``keep``
        (a scene key) rendered just before, where only the camera and the seed change."""
        r = self.scene.render
        if keep is None or keep != self.kept:
            r.use_persistent_data = False  # frees what Cycles kept (Blender's RNA update: RE_FreePersistentData)
        self.kept = None
        r.use_persistent_data = keep is not None
        self.scene.cycles.seed = int(seed)
        self.bpy.ops.render.render(write_still=True)
        self.kept = keep
        inp = self.oiio.ImageInput.open(self.exr)
        spec = inp.spec()
        pixels = np.asarray(inp.read_image(0, 0, 0, spec.nchannels, "float")).reshape(
            spec.height, spec.width, spec.nchannels)
        inp.close()
        os.remove(self.exr)  # nothing left in /dev/shm between renders, nor after a killed worker
        names = list(spec.channelnames)

        def channels(*wanted):
            missing = [n for n in wanted if n not in names]
            if missing:
                raise RuntimeError(f"the render has no channel {missing[0]} (it has {', '.join(names)})")
            return np.stack([pixels[..., names.index(n)] for n in wanted], axis=-1)

        rgba = channels(*(f"ViewLayer.Combined.{c}" for c in "RGBA")).astype(np.float32)
        index = np.rint(channels("ViewLayer.Object Index.X")[..., 0]).astype(np.int32)
        # Only the box of what was drawn crosses the pipe (an object is often a few % of the frame);
        # OpenImageIO reads EXR rows top first, as the caller's arrays are.
        drawn = (rgba[..., 3] > 0) | (index > 0)
        rows, cols = np.flatnonzero(drawn.any(axis=1)), np.flatnonzero(drawn.any(axis=0))
        if rows.size == 0:
            return {"box": np.zeros(4, np.int64), "rgba": rgba[:0, :0], "index": index[:0, :0]}
        y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        return {"box": np.array([x0, y0, x1, y1], np.int64), "rgba": rgba[y0:y1, x0:x1],
                "index": index[y0:y1, x0:x1]}

    def render(self, h: dict, a: dict) -> dict:
        oid = int(h["obj_id"])
        for key, made in self.objects.items():
            for ob, *_ in made:
                ob.hide_render = key != oid
        self._show("objects", "object_lights")
        self._object_lights(h["lights"])
        self._world(h["ambient"], h.get("environment_strength", 0.0), a.get("environment"))
        self._set_material(self.objects[oid], h.get("material"))
        B.set_camera(self.scene, self.cam, h["camera"])
        try:
            return self._render(h["seed"])
        finally:
            self._set_material(self.objects[oid], None)

    def set_scene(self, h: dict, a: dict) -> None:
        self._remove_placed()
        self.kept = None  # a scene sent again, even under the same key, is built afresh
        coll = self.coll["placed"]
        for j, obj in enumerate(h["objects"]):
            sub = {k[len(f"o{j}_"):]: v for k, v in a.items() if k.startswith(f"o{j}_")}
            self.placed += self._primitives(f"placed{j}", obj, sub, coll, j + 1, obj["T_world_from_obj"])
        for s, surface in enumerate(h["surfaces"]):
            key = f"s{s}_"
            me = B.mesh(self.bpy, f"surface{s}", a[key + "positions"], a[key + "indices"], a[key + "normals"],
                            a.get(key + "uv"))
            texture = None
            if surface["emissive"]:
                mat = B.emission_material(self.bpy, f"surface{s}", surface["glow"])
            else:
                texture = B.image(self.bpy, f"surface{s}", a[key + "texture"])
                mat, _ = B.principled_material(self.bpy, f"surface{s}", {"base_color": (1, 1, 1), "roughness": 0.9,
                                                        "metallic": 0.0}, texture)
            me.materials.append(mat)
            ob = self.bpy.data.objects.new(f"surface{s}", me)
            ob.pass_index = 0
            # The room casts no shadows, as in pyrender's scenes, whose ceiling light and ambient light reach
            # inside it: the sun shines through the ceiling and the world's ambient light through the walls.
            # The objects' shadows on the room and on each other stay, with light bounced off the room.
            ob.visible_shadow = False
            coll.objects.link(ob)
            self.placed.append((ob, None, me, mat, texture))
        self.placed_lights = []
        for k, light in enumerate(h["lights"]):
            kind = "SUN" if light["kind"] == "directional" else "SPOT"
            ob = self._lamp(f"scene_lamp{k}", kind, coll)
            ob.matrix_world = B.matrix(light["T_world_from_light"])
            ob.data.color = tuple(light["color"])
            if kind == "SUN":
                ob.data.energy = float(light["intensity"])
                ob.data.angle = math.radians(1.0)
            else:
                ob.data.energy = 4.0 * math.pi * float(light["intensity"])
                ob.data.spot_size = 2.0 * float(light["cone_rad"])
                ob.data.spot_blend = 0.2
                ob.data.shadow_soft_size = float(light["radius"])
            self.placed_lights.append(ob)
        self.placed_ambient = h["ambient"]
        self.placed_key = h["key"]

    def _remove_placed(self) -> None:
        self._remove(self.placed)
        self.placed = []
        for ob in getattr(self, "placed_lights", []):
            light = ob.data
            self.bpy.data.objects.remove(ob)
            self.bpy.data.lights.remove(light)
        self.placed_lights = []
        self.placed_key = None

    def render_scene(self, h: dict) -> dict:
        self._show("placed")
        self._world(self.placed_ambient)
        B.set_camera(self.scene, self.cam, h["camera"])
        return self._render(h["seed"], self.placed_key)


def main() -> int:
    answers = os.fdopen(int(sys.argv[1]), "wb")
    _quiet_stdout()
    requests = sys.stdin.buffer
    try:
        worker = Worker()
    except Exception:
        write_message(answers, {"error": traceback.format_exc()})
        return 1
    write_message(answers, {"ready": True, "blender": worker.bpy.app.version_string})
    while True:
        try:
            header, arrays = read_message(requests)
        except Exception:  # the caller is gone: stop
            return 0
        op = header.get("op")
        try:
            if op == "close":
                write_message(answers, {"ok": True})
                return 0
            out = {}
            if op == "init":
                worker.init(header)
            elif op == "object":
                worker.add_object(header, arrays)
            elif op == "render":
                out = worker.render(header, arrays)
            elif op == "scene":
                worker.set_scene(header, arrays)
            elif op == "render_scene":
                out = worker.render_scene(header)
            else:
                raise ValueError(f"unknown request {op!r}")
            write_message(answers, {"ok": True}, out)
        except Exception:
            write_message(answers, {"error": traceback.format_exc()})


if __name__ == "__main__":
    sys.exit(main())
