"""Scenes on pyrender: a :class:`pvnet_data.generation.scene.Scene` drawn
from a camera into colour, depth and an instance-index image.

Each scene is built into a ``pyrender.Scene`` once (its meshes, textures,
materials and lights uploaded when first drawn) and kept while its views are
drawn; the next scene replaces it, and pyrender frees from the OpenGL context
what the new one no longer holds, so a long run keeps one scene's worth of
memory. Scenes are drawn in OpenGL contexts of their own (one per image
size), apart from the single-object contexts of whole silhouettes, so that
switching between the two never uploads a mesh again.

The camera is exactly K (as for single objects: principal point + 0.5 for
pyrender's window coordinates), single-sampled (the adapter), so every pixel
is sampled at its centre. The index image is pyrender's segmentation pass:
each object drawn flat in a colour that encodes ``j + 1``, the room in
black, read back as bytes: exact, no blending; no lighting, textures or
shadows, and its colour alone is read back (the depth is the colour pass's).

A view costs what it must:

* **Shadow maps drawn once a scene.** Only the camera moves between a
  scene's views, and a directional or spot light's shadow map does not depend
  on it, so the first colour render of a scene draws the maps and later ones
  keep them (:func:`renderers.pyrender_adapter.kept_shadow_maps`) while the
  scene's nodes are as they were then (:func:`_shadow_state`: the build, each
  mesh node's pose and visibility, each light's pose and cone); any change,
  or a new scene, draws them again. The pixels are those of maps drawn
  afresh (``tests/renderers/test_pyrender_scene.py``). The lights are kept
  from one scene to the next (their colour, intensity and cone set in place),
  so that their 2048 x 2048 shadow textures are allocated once a context,
  and the room's lit surfaces share one texture, uploaded once a scene.
* **Whole silhouettes in the scene's context** (:meth:`SceneGLContext.silhouette`):
  a target alone, depth only, drawn into a corner of the scene's viewport as
  a tile context of that size draws it (its own pose made the identity, the
  camera put in its frame, its own depth range: the same transforms, so the
  same pixels), without switching to another OpenGL context per object.
"""

from __future__ import annotations

import itertools

import numpy as np
import pyrender

from pvnet_data.generation.materials import Factors
from pvnet_data.generation.renderer import Camera
from pvnet_data.generation.scene import Scene, SceneRender
from pvnet_data.geometry import camera_pose_gl_in_obj

from .pyrender_adapter import adapt, kept_shadow_maps, render_colour, render_depth_region, with_bounds

__all__ = ["SceneGLContext", "metallic_roughness_image", "set_intrinsics"]

_BUILDS = itertools.count()


def set_intrinsics(camera: "pyrender.IntrinsicsCamera", of: Camera) -> None:
    """pyrender's camera made ``of``'s: its K, the principal point moved by half
    a pixel (pyrender's window coordinates put pixel i's centre at i + 0.5,
    OpenCV's at i), its depth range."""
    camera.fx, camera.fy = of.fx, of.fy
    camera.cx, camera.cy = of.cx + 0.5, of.cy + 0.5
    camera.znear, camera.zfar = of.near, of.far


def _index_color(j: int) -> np.ndarray:
    """The segmentation colour of index ``j + 1`` (24 bits: red the low byte)."""
    k = j + 1
    return np.array([k & 255, (k >> 8) & 255, (k >> 16) & 255], np.uint8)


def _texture(image, textures: dict, key=None) -> pyrender.Texture:
    """A repeating RGB texture of ``image`` (an array, or a function that makes
    it, called only when ``textures`` has none yet), one per scene:
    ``textures`` holds them by ``key`` (default: the ``id`` of the image's
    array), so that the surfaces of one image share one."""
    key = id(image) if key is None else key
    texture = textures.get(key)
    if texture is None:
        sampler = pyrender.Sampler(wrapS=pyrender.constants.GLTF.REPEAT, wrapT=pyrender.constants.GLTF.REPEAT)
        source = image() if callable(image) else image
        texture = textures[key] = pyrender.Texture(source=np.ascontiguousarray(source), source_channels="RGB",
                                                   sampler=sampler)
    return texture


def metallic_roughness_image(surface) -> np.ndarray | None:
    """A surface's roughness and metallic maps as the texture pyrender 0.1.45's
    shader reads (``mesh.frag``: roughness x the texture's red, metallic x its
    green; not glTF's green and blue): red its roughness map (255 where it has
    none, times the roughness factor), green its metallic map (0 where none),
    blue 0. None for a surface with neither."""
    rough, metal = surface.roughness_map, surface.metallic_map
    if rough is None and metal is None:
        return None
    shape = (rough if rough is not None else metal).shape[:2]
    image = np.zeros((*shape, 3), np.uint8)
    image[..., 0] = 255 if rough is None else rough
    if metal is not None:
        image[..., 1] = metal
    return image


def _surface_material(surface, textures: dict) -> pyrender.MetallicRoughnessMaterial:
    """A lit room surface's material: its texture, factors and, from a PBR set,
    its metallic-roughness texture (:func:`metallic_roughness_image`) and its
    normal map (tangent space; pyrender's shader makes the tangents from the
    texture coordinates' screen derivatives, so the mesh needs none)."""
    f = surface.factors
    maps = {}
    if surface.roughness_map is not None or surface.metallic_map is not None:
        key = ("mr", id(surface.roughness_map), id(surface.metallic_map))
        maps["metallicRoughnessTexture"] = _texture(lambda: metallic_roughness_image(surface), textures, key)
    if surface.normal_map is not None:
        maps["normalTexture"] = _texture(surface.normal_map, textures)
    return pyrender.MetallicRoughnessMaterial(baseColorTexture=_texture(surface.texture, textures),
                                              baseColorFactor=f.base_color, metallicFactor=f.metallic,
                                              roughnessFactor=f.roughness, doubleSided=True, **maps)


def _surface_mesh(surface, textures: dict) -> pyrender.Mesh:
    """A room surface; ``textures`` holds the scene's pyrender textures
    (:func:`_texture`)."""
    m = surface.mesh
    if surface.emissive:
        material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[0.0, 0.0, 0.0, 1.0], emissiveFactor=surface.glow,
                                                      metallicFactor=0.0, roughnessFactor=1.0, doubleSided=True)
        uv = None
    else:
        material = _surface_material(surface, textures)
        uv = np.asarray(m.visual.uv, np.float64)
    primitive = pyrender.Primitive(positions=np.asarray(m.vertices, np.float64),
                                   normals=np.asarray(m.vertex_normals, np.float64), texcoord_0=uv,
                                   indices=np.asarray(m.faces, np.int64), material=material)
    return with_bounds(pyrender.Mesh([primitive]))


def _object_mesh(obj) -> pyrender.Mesh:
    mesh = pyrender.Mesh.from_trimesh(obj.mesh, smooth=True)
    for primitive in mesh.primitives:
        m = primitive.material
        if not isinstance(m, pyrender.MetallicRoughnessMaterial):
            continue
        f = obj.material.apply(Factors.of(m))
        m.baseColorFactor, m.roughnessFactor, m.metallicFactor = f.base_color, f.roughness, f.metallic
        m.alphaMode = "OPAQUE"  # pyrender makes vertex-coloured meshes BLEND: opaque objects, opaque here
    return with_bounds(mesh)


def _light(light, spare: dict) -> pyrender.Light:
    """A pyrender light for ``light`` (a :class:`~pvnet_data.generation.scene.SceneLight`):
    one of ``spare`` (by kind, from the last scene; its shadow texture kept)
    set in place, or a new one."""
    color, intensity = np.asarray(light.color, np.float64), float(light.intensity)
    kept = spare.get(light.kind)
    if kept:
        made = kept.pop()
    else:
        made = pyrender.DirectionalLight() if light.kind == "directional" else pyrender.SpotLight()
    made.color, made.intensity = color, intensity
    if light.kind != "directional":
        made.outerConeAngle = light.cone_rad  # first: pyrender checks the inner angle against the outer
        made.innerConeAngle = 0.8 * light.cone_rad
    return made


class _Built:
    """One scene as pyrender holds it; ``lights`` of an earlier build are used again."""

    def __init__(self, scene: Scene, lights: dict):
        self.key = scene.key
        self.serial = next(_BUILDS)  # tells builds apart for the kept shadow maps (ids of freed objects recur)
        self.pr = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=np.asarray(scene.ambient, np.float64))
        self.clip_range = scene.clip_range
        self.camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, *self.clip_range)
        self.camera_node = self.pr.add(self.camera, pose=np.eye(4))
        self.seg = {}
        self.object_nodes = []
        for j, obj in enumerate(scene.objects):
            node = self.pr.add(_object_mesh(obj), pose=np.asarray(obj.T_world_from_obj, np.float64))
            self.seg[node] = _index_color(j)
            self.object_nodes.append(node)
        textures: dict = {}
        for surface in scene.surfaces:
            node = self.pr.add(_surface_mesh(surface, textures), pose=np.eye(4))
            self.seg[node] = np.zeros(3, np.uint8)
        self.lights = [_light(light, lights) for light in scene.lights]
        for light, made in zip(scene.lights, self.lights):
            self.pr.add(made, pose=light.T_world_from_light)
        self.flags = pyrender.RenderFlags.NONE
        if scene.shadows:
            self.flags |= pyrender.RenderFlags.SHADOWS_DIRECTIONAL | pyrender.RenderFlags.SHADOWS_SPOT
        self.shadows_of = None  # the _shadow_state the lights' shadow maps were drawn in, None: not drawn

    def spare_lights(self) -> dict:
        """This build's lights by kind, for the next build."""
        spare: dict = {}
        for light in reversed(self.lights):
            kind = "directional" if isinstance(light, pyrender.DirectionalLight) else "spot"
            spare.setdefault(kind, []).append(light)
        return spare


def _shadow_state(b: _Built) -> tuple:
    """What a directional or spot light's shadow map depends on: the build, each
    mesh node's pose and visibility (the meshes and the scene's bounds follow)
    and each light's pose and cone. Every node is a child of the scene's root,
    so its matrix is its pose. The camera is not in it."""
    meshes = tuple((id(n), n.matrix.tobytes(), bool(n.mesh.is_visible)) for n in b.pr.mesh_nodes)
    lights = tuple((id(n), n.matrix.tobytes(), getattr(n.light, "outerConeAngle", None)) for n in b.pr.light_nodes)
    return b.serial, meshes, lights


class SceneGLContext:
    """Scene rendering in its own OpenGL context of one image size."""

    def __init__(self, width: int, height: int, shading: str):
        self.offscreen = pyrender.OffscreenRenderer(width, height)
        adapt(self.offscreen, shading)
        self.built: _Built | None = None
        self.keep_shadow_maps = True  # False: every colour render draws them afresh (the tests' reference)

    def _build(self, scene: Scene) -> _Built:
        if self.built is None or self.built.key != scene.key:
            lights = {} if self.built is None else self.built.spare_lights()
            self.built = _Built(scene, lights)  # the old scene's meshes leave the GL context at this scene's first draw
        return self.built

    def _colour(self, b: _Built):
        """Colour and depth of the view the camera is set to; the shadow maps
        kept while :func:`_shadow_state` is what they were drawn in."""
        shadows = bool(b.flags & (pyrender.RenderFlags.SHADOWS_DIRECTIONAL | pyrender.RenderFlags.SHADOWS_SPOT))
        state = _shadow_state(b) if shadows else None
        if shadows and self.keep_shadow_maps and b.shadows_of == state:
            with kept_shadow_maps(self.offscreen):
                return self.offscreen.render(b.pr, flags=b.flags)
        b.shadows_of = None  # until this render has drawn them
        out = self.offscreen.render(b.pr, flags=b.flags)
        b.shadows_of = state
        return out

    def render(self, scene: Scene, R_cam_from_world, t_cam_from_world, K, colour: bool = True) -> SceneRender:
        """Colour, depth and ids; ``colour=False`` skips the colour pass (the
        labels only, for a backend that draws the colour itself): ``rgb`` is None."""
        b = self._build(scene)
        camera = Camera.of(K, self.offscreen.viewport_width, self.offscreen.viewport_height, R_cam_from_world,
                           t_cam_from_world, b.clip_range)
        set_intrinsics(b.camera, camera)
        b.pr.set_pose(b.camera_node, camera_pose_gl_in_obj(camera.R, camera.t))
        color = None
        if colour:
            color, depth = self._colour(b)
            color = np.ascontiguousarray(color[..., :3])
            seg = render_colour(self.offscreen, b.pr, pyrender.RenderFlags.SEG, b.seg)
        else:
            seg, depth = self.offscreen.render(b.pr, flags=pyrender.RenderFlags.SEG, seg_node_map=b.seg)
        seg = np.asarray(seg[..., :3], np.int32)
        ids = seg[..., 0] | (seg[..., 1] << 8) | (seg[..., 2] << 16)
        return SceneRender(color, np.ascontiguousarray(depth, dtype=np.float32), ids)

    def silhouette(self, scene: Scene, j: int, camera: Camera) -> np.ndarray | None:
        """The depth, (h, w) float32, of ``scene.objects[j]`` alone seen by
        ``camera`` (its pose the object's camera-from-object, its image the
        tile's; module docstring), drawn in this context as a context of the
        tile's size draws it; None where that cannot be done here (the tile
        larger than this viewport, or framebuffers: EGL)."""
        b = self._build(scene)
        node = b.object_nodes[j]
        pose, near_far = node.matrix, (b.camera.znear, b.camera.zfar)
        visible = [(n, n.mesh.is_visible) for n in b.pr.mesh_nodes]
        try:
            for n, _ in visible:
                n.mesh.is_visible = n is node
            b.pr.set_pose(node, np.eye(4))
            set_intrinsics(b.camera, camera)
            b.pr.set_pose(b.camera_node, camera_pose_gl_in_obj(camera.R, camera.t))
            depth = render_depth_region(self.offscreen, b.pr, camera.width, camera.height)
        finally:
            for n, was in visible:
                n.mesh.is_visible = was
            b.pr.set_pose(node, pose)  # its pose again, bit for bit: the kept shadow maps are still the scene's
            b.camera.znear, b.camera.zfar = near_far
        return None if depth is None else np.ascontiguousarray(depth, dtype=np.float32)

    def delete(self) -> None:
        self.built = None
        self.offscreen.delete()
