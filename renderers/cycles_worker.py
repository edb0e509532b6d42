"""The Blender side of the Cycles backend: a process that renders with bpy.

Run by :class:`renderers.cycles_renderer.CyclesRenderer` with the Python of
Blender's own environment (``bpy`` 5.0.1 and numpy < 2, see
``docs/design/cycles.md``): ``python cycles_worker.py FD`` reads requests from
stdin and writes each answer to file descriptor FD, a pipe of its own, so that
what Blender prints (``Fra:``, ``Saved:``) never mixes with the answers; its
own stdout goes to stderr. It ignores Ctrl-C: pvnet-data, which gets it too,
stops and closes the worker. It imports nothing of pvnet-data but
:mod:`cycles_protocol` (beside it), and knows nothing of specs: it gets
geometry, materials, lights and an OpenCV camera, all in metres, and answers
colour (linear, straight from Cycles' film) and the object-index pass, cut to
the box of what was drawn (``box``: x0, y0, x1, y1).

Requests (``op`` in the header):

``init``
    The spec's ``cycles:`` settings, every field by its name (samples,
    denoise, light paths, threads, device, film filter, lamp radius; the seed
    comes with each render).
``object``
    A mesh to keep by id for ``render``: its primitives as pyrender made them
    (positions, normals, indices, texture coordinates, vertex colours, base
    colour texture and factor, roughness, metallic).
``render``
    One kept object at the origin (the object frame is Blender's world) seen
    by a camera at ``T_cam_from_obj``, lit by point lamps, an ambient world
    colour and, when given, an environment image; its primitives' factors for
    this render when it has a material of its own (else those it was sent with).
``scene``
    Replace the placed scene: objects with poses and pass indices, the room's
    surfaces (a PBR set's roughness, metallic and normal maps too), spot and sun lamps, ambient.
``render_scene``
    The placed scene from a camera at ``T_cam_from_world``.
``close``
    Exit.

Every value comes derived (materials applied, lamp power in watts, the camera's depth range): the
worker sets them in Blender and computes none. It is split by what each part holds: :class:`Film`
(Cycles' settings, the render and reading it back), :class:`Worlds` (ambient and environment light),
:class:`KeptObjects` (the object renders' meshes and point lamps), :class:`PlacedScene` (the placed
scene), and :class:`Worker`, which owns them and answers the requests.

The camera is exactly the OpenCV K: :func:`renderers.cycles_bpy.set_camera`, ``docs/design/cycles.md``.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import traceback

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cycles_bpy as B  # noqa: E402
from cycles_protocol import read_message, write_message  # noqa: E402

__all__ = ["Film", "KeptObjects", "PlacedScene", "Worker", "Worlds", "main"]


def _quiet_stdout() -> None:
    """Blender prints progress to fd 1: send it to stderr (which the caller keeps)."""
    sys.stdout.flush()
    os.dup2(2, 1)


def _collection(bpy, scene, name: str):
    c = bpy.data.collections.new(name)
    scene.collection.children.link(c)
    return c


def _lamp(bpy, name: str, kind: str, collection):
    light = bpy.data.lights.new(name, kind)
    ob = bpy.data.objects.new(name, light)
    ob.visible_camera = False
    collection.objects.link(ob)
    return ob


def _primitives(bpy, name: str, h: dict, a: dict, collection, pass_index: int, matrix=None) -> list:
    """Blender objects of a mesh's primitives (``h["primitives"]``: their factors;
    ``a``: their arrays by ``p{k}_`` name): ``[(object, nodes, mesh, material, images)]``."""
    made = []
    for k, p in enumerate(h["primitives"]):
        key = f"p{k}_"
        texture = B.image(bpy, f"{name}_{k}_tex", a[key + "texture"]) if key + "texture" in a else None
        me = B.mesh(bpy, f"{name}_{k}", a[key + "positions"], a[key + "indices"], a.get(key + "normals"),
                    a.get(key + "uv"), a.get(key + "color"))
        mat, nodes = B.principled_material(bpy, f"{name}_{k}", p, texture, key + "color" in a)
        me.materials.append(mat)
        ob = bpy.data.objects.new(f"{name}_{k}", me)
        ob.pass_index = pass_index
        if matrix is not None:
            ob.matrix_world = B.matrix(matrix)
        collection.objects.link(ob)
        made.append((ob, nodes, me, mat, [texture] if texture is not None else []))
    return made


def _remove(bpy, made: list) -> None:
    data = bpy.data
    for ob, _, me, mat, images in made:
        data.objects.remove(ob)
        data.meshes.remove(me)
        data.materials.remove(mat)
        for image in images:
            data.images.remove(image)


class Film:
    """Cycles' settings, the render, and its film read back (colour and object index)."""

    def __init__(self, bpy, scene):
        self.bpy, self.scene = bpy, scene
        site = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(bpy.__file__)))),
                            "python", "lib", f"python{sys.version_info[0]}.{sys.version_info[1]}", "site-packages")
        if site not in sys.path:
            sys.path.append(site)  # the OpenImageIO that the bpy wheel ships, to read the EXR back
        import OpenImageIO

        self.oiio = OpenImageIO
        self.exr = os.path.join("/dev/shm" if os.path.isdir("/dev/shm") else os.environ.get("TMPDIR", "/tmp"),
                                f"pvnet-data-cycles-{os.getpid()}.exr")
        self.kept = None  # the scene whose views Cycles' persistent data now holds (see render)

    def configure(self, settings: dict) -> None:
        B.configure_cycles(self.bpy, self.scene, settings, self.exr)

    def forget(self) -> None:
        """What Cycles keeps is no view's any more (a scene sent again, even under the same key, is new)."""
        self.kept = None

    def render(self, seed: int, keep=None) -> dict:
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
        return self._read()

    def _read(self) -> dict:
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


class Worlds:
    """The world: an ambient colour, or an ambient colour plus an environment photo."""

    def __init__(self, bpy, scene):
        self.bpy, self.scene = bpy, scene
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
        self.env_image = None
        self.ambient = None  # the colour of the ambient world when it is the scene's world (see set)
        scene.world = plain

    def set(self, ambient, strength: float = 0.0, image=None) -> None:
        """The ambient world only when it changes (as :meth:`Worker._show`: a value set updates the world)."""
        if image is None:
            colour = tuple(float(c) for c in ambient)
            if colour == self.ambient:
                return
            self.scene.world = self.worlds["ambient"]
            self.ambient_node.inputs["Color"].default_value = (*colour, 1.0)
            self.ambient_node.inputs["Strength"].default_value = 1.0
            self.ambient = colour
            return
        self.ambient = None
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


class KeptObjects:
    """The objects of object renders, kept by id, and their point lamps."""

    def __init__(self, bpy, scene):
        self.bpy = bpy
        self.collection = _collection(bpy, scene, "objects")
        self.lamp_collection = _collection(bpy, scene, "object_lights")
        self.objects: dict[int, list] = {}  # obj_id -> [(blender object, material nodes, ...)]
        self.lamps: list = []  # the point lamps, in the order they were made
        self.lamp_radius = 0.0

    def add(self, h: dict, a: dict) -> None:
        oid = int(h["obj_id"])
        if oid in self.objects:
            _remove(self.bpy, self.objects.pop(oid))
        self.objects[oid] = _primitives(self.bpy, f"obj{oid}", h, a, self.collection, 1)

    def show_only(self, oid: int) -> None:
        for key, made in self.objects.items():
            for ob, *_ in made:
                ob.hide_render = key != oid

    def set_factors(self, oid: int, factors: list | None) -> None:
        """Object ``oid``'s primitives in ``factors`` (one dict each), or in their own when None."""
        for k, (_, n, *_) in enumerate(self.objects[oid]):
            if factors is None:
                rgb, rough, metal = n["base"], n["roughness"], n["metallic"]
            else:
                rgb, rough, metal = factors[k]["base_color"], factors[k]["roughness"], factors[k]["metallic"]
            n["factor"].outputs[0].default_value = (*rgb, 1.0)
            n["bsdf"].inputs["Roughness"].default_value = float(rough)
            n["bsdf"].inputs["Metallic"].default_value = float(metal)

    def set_lamps(self, lights: list) -> None:
        while len(self.lamps) < len(lights):
            self.lamps.append(_lamp(self.bpy, f"lamp{len(self.lamps)}", "POINT", self.lamp_collection))
        for k, ob in enumerate(self.lamps):  # the first len(lights) lamps, in the order they were linked
            ob.hide_render = k >= len(lights)
            if k < len(lights):
                lamp = lights[k]
                ob.location = tuple(lamp["position"])
                ob.data.color = tuple(lamp["color"])
                ob.data.energy = float(lamp["power"])
                ob.data.shadow_soft_size = float(self.lamp_radius)


class PlacedScene:
    """The placed scene: its objects (pass index j + 1), the room (0), its lamps and ambient light."""

    def __init__(self, bpy, scene):
        self.bpy = bpy
        self.collection = _collection(bpy, scene, "placed")
        self.made: list = []  # Blender objects, meshes, materials, images
        self.lamps: list = []
        self.ambient = (0.0, 0.0, 0.0)
        self.key = None
        self.lamp_radius = 0.0

    def set(self, h: dict, a: dict) -> None:
        self.clear()
        for j, obj in enumerate(h["objects"]):
            sub = {k[len(f"o{j}_"):]: v for k, v in a.items() if k.startswith(f"o{j}_")}
            self.made += _primitives(self.bpy, f"placed{j}", obj, sub, self.collection, j + 1,
                                     obj["T_world_from_obj"])
        for s, surface in enumerate(h["surfaces"]):
            self._surface(s, surface, a)
        for k, light in enumerate(h["lights"]):
            self._light(k, light)
        self.ambient = h["ambient"]
        self.key = h["key"]

    def _surface(self, s: int, surface: dict, a: dict) -> None:
        bpy, key = self.bpy, f"s{s}_"
        me = B.mesh(bpy, f"surface{s}", a[key + "positions"], a[key + "indices"], a[key + "normals"], a.get(key + "uv"))
        if surface["emissive"]:
            mat, images = B.emission_material(bpy, f"surface{s}", surface["glow"]), []
        else:  # its texture, and a PBR set's maps where it has them
            mat, images = B.room_material(bpy, f"surface{s}", surface["material"],
                                          {k[len(key):]: v for k, v in a.items() if k.startswith(key)})
        me.materials.append(mat)
        ob = bpy.data.objects.new(f"surface{s}", me)
        ob.pass_index = 0
        # The room casts no shadows, as in pyrender's scenes, whose ceiling light and ambient light reach
        # inside it: the sun shines through the ceiling and the world's ambient light through the walls.
        # The objects' shadows on the room and on each other stay, with light bounced off the room.
        ob.visible_shadow = False
        self.collection.objects.link(ob)
        self.made.append((ob, None, me, mat, images))

    def _light(self, k: int, light: dict) -> None:
        kind = "SUN" if light["kind"] == "directional" else "SPOT"
        ob = _lamp(self.bpy, f"scene_lamp{k}", kind, self.collection)
        ob.matrix_world = B.matrix(light["T_world_from_light"])
        ob.data.color = tuple(light["color"])
        ob.data.energy = float(light["power"])
        if kind == "SUN":
            ob.data.angle = math.radians(1.0)
        else:
            ob.data.spot_size = 2.0 * float(light["cone_rad"])
            ob.data.spot_blend = 0.2
            ob.data.shadow_soft_size = float(self.lamp_radius)
        self.lamps.append(ob)

    def clear(self) -> None:
        _remove(self.bpy, self.made)
        self.made = []
        for ob in self.lamps:
            light = ob.data
            self.bpy.data.objects.remove(ob)
            self.bpy.data.lights.remove(light)
        self.lamps = []
        self.key = None


class Worker:
    """The worker's Blender, its parts, and the requests they answer."""

    def __init__(self):
        import bpy

        self.bpy = bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        self.scene = bpy.context.scene
        self.film = Film(bpy, self.scene)
        self.kept = KeptObjects(bpy, self.scene)
        self.placed = PlacedScene(bpy, self.scene)
        cam = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
        self.scene.collection.objects.link(cam)
        self.scene.camera = cam
        self.cam = cam
        self.worlds = Worlds(bpy, self.scene)
        self.shown = None

    def _show(self, *names: str) -> None:
        """Only the collections ``names`` rendered, set when they change: setting ``exclude`` (or the world's
        colour), even to the value it has, updates Blender's depsgraph, and Cycles rebuilds the BVH of the
        scene it keeps between views (20 to 35 ms a view of a room)."""
        if names == self.shown:
            return
        for child in self.bpy.context.view_layer.layer_collection.children:
            child.exclude = child.name not in names
        self.shown = names

    def init(self, h: dict, a: dict) -> None:
        self.film.configure(h)
        self.kept.lamp_radius = self.placed.lamp_radius = float(h["lamp_radius_m"])

    def add_object(self, h: dict, a: dict) -> None:
        self.kept.add(h, a)

    def render(self, h: dict, a: dict) -> dict:
        oid = int(h["obj_id"])
        self.kept.show_only(oid)
        self._show("objects", "object_lights")
        self.kept.set_lamps(h["lights"])
        self.worlds.set(h["ambient"], h.get("environment_strength", 0.0), a.get("environment"))
        self.kept.set_factors(oid, h.get("primitives"))
        B.set_camera(self.scene, self.cam, h["camera"])
        try:
            return self.film.render(h["seed"])
        finally:
            self.kept.set_factors(oid, None)

    def set_scene(self, h: dict, a: dict) -> None:
        self.placed.set(h, a)
        self.film.forget()

    def render_scene(self, h: dict, a: dict) -> dict:
        self._show("placed")
        self.worlds.set(self.placed.ambient)
        B.set_camera(self.scene, self.cam, h["camera"])
        return self.film.render(h["seed"], self.placed.key)

    def answer(self, op: str, header: dict, arrays: dict) -> dict:
        """Do request ``op``; what it answers (arrays by name, or none)."""
        handlers = {"init": self.init, "object": self.add_object, "render": self.render, "scene": self.set_scene,
                    "render_scene": self.render_scene}
        if op not in handlers:
            raise ValueError(f"unknown request {op!r}")
        return handlers[op](header, arrays) or {}


def main() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is pvnet-data's (module docstring)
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
            write_message(answers, {"ok": True}, worker.answer(op, header, arrays))
        except Exception:
            write_message(answers, {"error": traceback.format_exc()})


if __name__ == "__main__":
    sys.exit(main())
