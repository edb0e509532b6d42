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
black, read back as bytes: exact, no blending.
"""

from __future__ import annotations

import numpy as np
import pyrender

from pvnet_data.generation.materials import Factors
from pvnet_data.generation.renderer import Camera
from pvnet_data.generation.scene import Scene, SceneRender
from pvnet_data.geometry import camera_pose_gl_in_obj

from .pyrender_adapter import adapt, with_bounds

__all__ = ["SceneGLContext", "set_intrinsics"]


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


def _surface_mesh(surface) -> pyrender.Mesh:
    m = surface.mesh
    if surface.emissive:
        material = pyrender.MetallicRoughnessMaterial(baseColorFactor=[0.0, 0.0, 0.0, 1.0], emissiveFactor=surface.glow,
                                                      metallicFactor=0.0, roughnessFactor=1.0, doubleSided=True)
        uv = None
    else:
        sampler = pyrender.Sampler(wrapS=pyrender.constants.GLTF.REPEAT, wrapT=pyrender.constants.GLTF.REPEAT)
        texture = pyrender.Texture(source=np.ascontiguousarray(surface.texture), source_channels="RGB",
                                   sampler=sampler)
        f = surface.factors
        material = pyrender.MetallicRoughnessMaterial(baseColorTexture=texture, baseColorFactor=f.base_color,
                                                      metallicFactor=f.metallic, roughnessFactor=f.roughness,
                                                      doubleSided=True)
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


class _Built:
    """One scene as pyrender holds it."""

    def __init__(self, scene: Scene):
        self.key = scene.key
        self.pr = pyrender.Scene(bg_color=[0.0, 0.0, 0.0, 0.0], ambient_light=np.asarray(scene.ambient, np.float64))
        self.clip_range = scene.clip_range
        self.camera = pyrender.IntrinsicsCamera(1.0, 1.0, 0.0, 0.0, *self.clip_range)
        self.camera_node = self.pr.add(self.camera, pose=np.eye(4))
        self.seg = {}
        for j, obj in enumerate(scene.objects):
            node = self.pr.add(_object_mesh(obj), pose=np.asarray(obj.T_world_from_obj, np.float64))
            self.seg[node] = _index_color(j)
        for surface in scene.surfaces:
            node = self.pr.add(_surface_mesh(surface), pose=np.eye(4))
            self.seg[node] = np.zeros(3, np.uint8)
        for light in scene.lights:
            color, intensity = np.asarray(light.color, np.float64), float(light.intensity)
            if light.kind == "directional":
                made = pyrender.DirectionalLight(color=color, intensity=intensity)
            else:
                made = pyrender.SpotLight(color=color, intensity=intensity, innerConeAngle=0.8 * light.cone_rad,
                                          outerConeAngle=light.cone_rad)
            self.pr.add(made, pose=light.T_world_from_light)
        self.flags = pyrender.RenderFlags.NONE
        if scene.shadows:
            self.flags |= pyrender.RenderFlags.SHADOWS_DIRECTIONAL | pyrender.RenderFlags.SHADOWS_SPOT


class SceneGLContext:
    """Scene rendering in its own OpenGL context of one image size."""

    def __init__(self, width: int, height: int, shading: str):
        self.offscreen = pyrender.OffscreenRenderer(width, height)
        adapt(self.offscreen, shading)
        self.built: _Built | None = None

    def render(self, scene: Scene, R_cam_from_world, t_cam_from_world, K, colour: bool = True) -> SceneRender:
        """Colour, depth and ids; ``colour=False`` skips the colour pass (the
        labels only, for a backend that draws the colour itself): ``rgb`` is None."""
        if self.built is None or self.built.key != scene.key:
            self.built = _Built(scene)  # the old scene's meshes leave the GL context at this scene's first draw
        b = self.built
        camera = Camera.of(K, self.offscreen.viewport_width, self.offscreen.viewport_height, R_cam_from_world,
                           t_cam_from_world, b.clip_range)
        set_intrinsics(b.camera, camera)
        b.pr.set_pose(b.camera_node, camera_pose_gl_in_obj(camera.R, camera.t))
        color = None
        if colour:
            color, depth = self.offscreen.render(b.pr, flags=b.flags)
            color = np.ascontiguousarray(color[..., :3])
        seg, seg_depth = self.offscreen.render(b.pr, flags=pyrender.RenderFlags.SEG, seg_node_map=b.seg)
        seg = np.asarray(seg[..., :3], np.int32)
        ids = seg[..., 0] | (seg[..., 1] << 8) | (seg[..., 2] << 16)
        depth = depth if colour else seg_depth
        return SceneRender(color, np.ascontiguousarray(depth, dtype=np.float32), ids)

    def delete(self) -> None:
        self.built = None
        self.offscreen.delete()
