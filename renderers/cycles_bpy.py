"""What the Blender worker (:mod:`renderers.cycles_worker`) builds in Blender
from numpy arrays: images, meshes, principled materials, emission, and the
OpenCV camera. Functions of ``bpy`` (passed in: this module imports no Blender
at import time); run only in Blender's own environment."""

from __future__ import annotations

import numpy as np

__all__ = ["configure_cycles", "emission_material", "image", "matrix", "mesh", "output_only", "principled_material",
           "room_material", "set_camera"]


def _use_device(bpy, cycles, device: str) -> None:
    """Cycles on the CPU, or on every CUDA or OptiX device Blender finds."""
    if device == "CPU":
        cycles.device = "CPU"
        return
    prefs = bpy.context.preferences.addons["cycles"].preferences
    prefs.compute_device_type = device
    prefs.get_devices()
    found = [d for d in prefs.devices if d.type == device]
    if not found:
        raise RuntimeError(f"cycles.device {device}: Blender finds no {device} device "
                           f"(it sees: {', '.join(d.type for d in prefs.devices) or 'none'})")
    for d in prefs.devices:
        d.use = d.type == device
    cycles.device = "GPU"


def configure_cycles(bpy, scene, settings: dict, exr: str) -> None:
    """``scene`` rendered by Cycles with ``settings`` (the spec's ``cycles:``
    fields by name) into a multilayer EXR at ``exr``: colour (Standard view,
    transparent film) and the object-index pass; no adaptive sampling, no
    animated seed, no light tree."""
    s = scene
    s.render.engine = "CYCLES"
    c = s.cycles
    c.samples = int(settings["samples"])
    c.use_adaptive_sampling = False
    c.use_denoising = bool(settings["denoise"])
    c.use_animated_seed = False
    c.use_light_tree = False  # a few lamps: the tree costs more than it saves (30 % of a room's view)
    for name in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
                 "transparent_max_bounces"):
        setattr(c, name, int(settings[name]))  # the spec's fields are Cycles' own names
    c.filter_width = float(settings["filter_width"])
    c.pixel_filter_type = "BLACKMAN_HARRIS"
    _use_device(bpy, c, settings["device"])
    threads = int(settings["threads"])
    s.render.threads_mode = "FIXED" if threads > 0 else "AUTO"
    if threads > 0:
        s.render.threads = threads
    s.render.use_persistent_data = False  # kept only between the views of one scene: see cycles_worker.Film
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
    s.render.filepath = exr


def matrix(M):
    from mathutils import Matrix

    return Matrix(np.asarray(M, np.float64).reshape(4, 4).tolist())


def image(bpy, name: str, pixels: np.ndarray, colour: bool = True):
    """A packed Blender image from an (h, w, C) or (h, w) uint8 array, row 0
    at the top; ``colour=False``: non-colour data (roughness, metallic, a
    normal map), read as it is stored, not sRGB-decoded."""
    h, w = pixels.shape[:2]
    img = bpy.data.images.new(name, w, h, alpha=True)
    if not colour:
        img.colorspace_settings.name = "Non-Color"
    rgba = np.ones((h, w, 4), np.float32)
    c = pixels.shape[2] if pixels.ndim == 3 else 1
    src = pixels.reshape(h, w, c)[::-1].astype(np.float32) / 255.0
    rgba[..., :3] = src[..., :3] if c >= 3 else src[..., :1]
    if c == 4:
        rgba[..., 3] = src[..., 3]
    img.pixels.foreach_set(rgba.ravel())
    img.pack()
    return img


def mesh(bpy, name: str, positions, indices, normals=None, uv=None, color=None):
    v = np.asarray(positions, np.float32).reshape(-1, 3)
    f = np.asarray(indices, np.int32).reshape(-1, 3)
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.ravel())
    me.loops.add(3 * len(f))
    me.loops.foreach_set("vertex_index", f.ravel())
    me.polygons.add(len(f))
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * len(f), 3, dtype=np.int32))
    if uv is not None:
        layer = me.uv_layers.new(name="uv")
        uv = np.asarray(uv, np.float32).reshape(-1, 2)
        layer.data.foreach_set("uv", uv[f.ravel()].ravel())  # pyrender's v is OpenGL's: up, as Blender's
    if color is not None:
        col = np.ones((len(v), 4), np.float32)
        c = np.asarray(color, np.float32).reshape(len(v), -1)
        col[:, :c.shape[1]] = c
        attr = me.color_attributes.new("Col", "FLOAT_COLOR", "POINT")
        attr.data.foreach_set("color_srgb", col.ravel())  # mesh colours are sRGB, as photos are
    me.update(calc_edges=True)
    me.validate(verbose=False)
    me.polygons.foreach_set("use_smooth", np.ones(len(f), bool))
    if normals is not None:
        me.normals_split_custom_set_from_vertices(np.asarray(normals, np.float32).reshape(-1, 3).tolist())
    return me


def principled_material(bpy, name: str, p: dict, texture=None, has_color=False):
    """A principled BSDF: base colour = factor x texture x vertex colour; roughness, metallic."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    factor = nt.nodes.new("ShaderNodeRGB")
    base = np.asarray(p["base_color"], np.float64)
    factor.outputs[0].default_value = (*base[:3], 1.0)
    colour = factor.outputs[0]
    for source in ("texture", "color"):
        if source == "texture" and texture is None or source == "color" and not has_color:
            continue
        if source == "texture":
            node = nt.nodes.new("ShaderNodeTexImage")
            node.image = texture
            node.interpolation = "Linear"
            out = node.outputs["Color"]
        else:
            node = nt.nodes.new("ShaderNodeAttribute")
            node.attribute_type = "GEOMETRY"
            node.attribute_name = "Col"
            out = node.outputs["Color"]
        mix = nt.nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.blend_type = "MULTIPLY"
        mix.inputs["Factor"].default_value = 1.0
        nt.links.new(colour, mix.inputs["A"])
        nt.links.new(out, mix.inputs["B"])
        colour = mix.outputs["Result"]
    nt.links.new(colour, bsdf.inputs["Base Color"])
    bsdf.inputs["Roughness"].default_value = float(p["roughness"])
    bsdf.inputs["Metallic"].default_value = float(p["metallic"])
    return mat, {"factor": factor, "bsdf": bsdf, "base": base[:3].copy(),
                 "roughness": float(p["roughness"]), "metallic": float(p["metallic"])}


def room_material(bpy, name: str, p: dict, a: dict) -> tuple:
    """A lit room surface's principled BSDF (``p``: its factors) of its arrays
    ``a``: the base colour ``texture`` (sRGB), and where a PBR set gives them,
    ``roughness`` and ``metallic`` maps (non-colour) into those inputs and a
    ``normal`` map (non-colour, OpenGL's convention, as Blender's) through a
    tangent-space Normal Map node on the mesh's ``uv`` layer (Blender makes
    its tangents); ``(material, images)``."""
    texture = image(bpy, name, a["texture"])
    mat, nodes = principled_material(bpy, name, p, texture)
    nt, bsdf, images = mat.node_tree, nodes["bsdf"], [texture]
    for kind in ("roughness", "metallic", "normal"):
        if kind not in a:
            continue
        images.append(image(bpy, f"{name}_{kind}", a[kind], colour=False))
        node = nt.nodes.new("ShaderNodeTexImage")
        node.image = images[-1]
        node.interpolation = "Linear"
        if kind == "normal":
            normal = nt.nodes.new("ShaderNodeNormalMap")
            normal.space = "TANGENT"
            normal.uv_map = "uv"
            nt.links.new(node.outputs["Color"], normal.inputs["Color"])
            nt.links.new(normal.outputs["Normal"], bsdf.inputs["Normal"])
        else:
            nt.links.new(node.outputs["Color"], bsdf.inputs["Roughness" if kind == "roughness" else "Metallic"])
    return mat, images


def output_only(node_tree, output: str):
    """Remove every node of ``node_tree`` but its output node ``output``, and return that."""
    out = node_tree.nodes[output]
    for n in list(node_tree.nodes):
        if n.name != out.name:  # compare names: bpy hands out a new wrapper object at each access
            node_tree.nodes.remove(n)
    return out


def emission_material(bpy, name: str, glow):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    out = output_only(nt, "Material Output")
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*glow, 1.0)
    em.inputs["Strength"].default_value = 1.0
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat


def set_camera(scene, camera, cam: dict) -> None:
    """The OpenCV camera (K, image size, T_cam_from_world) as Blender's: pixel
    i's centre is at i in OpenCV and at i + 0.5 in Blender, hence the shifts."""
    K = np.asarray(cam["K"], np.float64)
    W, H = int(cam["width"]), int(cam["height"])
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = W, H, 100
    if fy >= fx:
        r.pixel_aspect_x, r.pixel_aspect_y = fy / fx, 1.0
    else:
        r.pixel_aspect_x, r.pixel_aspect_y = 1.0, fx / fy
    ycor = r.pixel_aspect_y / r.pixel_aspect_x
    c = camera.data
    c.type = "PERSP"
    c.sensor_fit = "HORIZONTAL"
    c.sensor_width = 36.0
    c.lens_unit = "MILLIMETERS"
    c.lens = fx * c.sensor_width / W
    c.shift_x = ((W - 1) / 2.0 - cx) / W
    c.shift_y = (cy - (H - 1) / 2.0) * ycor / W
    c.clip_start, c.clip_end = float(cam["near"]), float(cam["far"])
    R = np.asarray(cam["R"], np.float64)
    t = np.asarray(cam["t"], np.float64).reshape(3)
    M = np.eye(4)
    M[:3, :3] = R.T @ np.diag([1.0, -1.0, -1.0])  # OpenCV axes (x right, y down, z ahead) to Blender's
    M[:3, 3] = -R.T @ t
    camera.matrix_world = matrix(M)
