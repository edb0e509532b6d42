"""Ground truth by ray casting (Embree through trimesh), independent of OpenGL."""

from __future__ import annotations

import numpy as np


def raycast(mesh, R, t, K, width, height, x0=0, y0=0):
    """Hit mask and depth (z in the camera frame) at the centre of every pixel
    of the window [x0, x0 + width) x [y0, y0 + height), OpenCV convention."""
    import pytest

    pytest.importorskip("embreex", reason="ground-truth ray casting needs embreex (the test extra)")
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    vv, uu = np.mgrid[y0:y0 + height, x0:x0 + width].astype(np.float64)
    pix = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)
    rays_cam = pix @ np.linalg.inv(K).T
    dirs = rays_cam @ np.asarray(R)  # rows: R^T @ ray
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origin = -np.asarray(R).T @ np.asarray(t)
    locs, ray_idx, _ = RayMeshIntersector(mesh).intersects_location(
        np.repeat(origin[None], len(dirs), 0), dirs, multiple_hits=False)
    hit = np.zeros(len(dirs), bool)
    hit[ray_idx] = True
    z = np.zeros(len(dirs))
    z[ray_idx] = (locs @ np.asarray(R).T + np.asarray(t))[:, 2]
    return hit.reshape(height, width), z.reshape(height, width)


def raycast_scene(scene, R, t, K, width, height):
    """``(ids, depth)`` of a :class:`pvnet_data.generation.scene.Scene` at the
    centre of every pixel: ``j + 1`` where ``scene.objects[j]`` is the first
    surface hit, 0 on the room or nothing; depth along the optical axis."""
    import pytest
    import trimesh

    pytest.importorskip("embreex", reason="ground-truth ray casting needs embreex (the test extra)")
    parts, owner = [], []
    for j, obj in enumerate(scene.objects):
        m = obj.mesh.copy()
        m.apply_transform(obj.T_world_from_obj)
        parts.append(m)
        owner.append(np.full(len(m.faces), j + 1))
    for surface in scene.surfaces:
        parts.append(surface.mesh)
        owner.append(np.zeros(len(surface.mesh.faces), int))
    world = trimesh.util.concatenate([trimesh.Trimesh(p.vertices, p.faces, process=False) for p in parts])
    owner = np.concatenate(owner)
    face, z = raycast_faces(world, R, t, K, width, height)
    return np.where(face >= 0, owner[np.maximum(face, 0)], 0).astype(np.int32), z


def raycast_faces(mesh, R, t, K, width, height):
    """``(face, z)`` at the centre of every pixel: the index of the triangle of
    ``mesh`` (posed by R, t) a ray first hits, -1 for none, and its depth (0 for none)."""
    import pytest

    pytest.importorskip("embreex", reason="ground-truth ray casting needs embreex (the test extra)")
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    vv, uu = np.mgrid[0:height, 0:width].astype(np.float64)
    pix = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)
    dirs = (pix @ np.linalg.inv(K).T) @ np.asarray(R)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origin = -np.asarray(R).T @ np.asarray(t)
    tri, ray, locs = RayMeshIntersector(mesh).intersects_id(np.repeat(origin[None], len(dirs), 0), dirs,
                                                           multiple_hits=False, return_locations=True)
    face, z = np.full(len(dirs), -1), np.zeros(len(dirs))
    face[ray] = tri
    z[ray] = (locs @ np.asarray(R).T + np.asarray(t))[:, 2]
    return face.reshape(height, width), z.reshape(height, width)


class RaycastRenderer:
    """The renderer interface (``pvnet_data.generation.renderer.Renderer``) by ray
    casting: depth exact at pixel centres, colour a flat shade by surface depth.
    It lets the job engine, the parts and the commands' library functions run in
    tests without OpenGL (it needs embreex, the test extra)."""

    def __init__(self):
        self.meshes = {}

    def add_object(self, obj_id, mesh):
        self.meshes[obj_id] = mesh

    def render(self, obj_id, R, t, K, width, height, lighting, material=None):
        from pvnet_data.generation.renderer import RenderResult

        hit, z = raycast(self.meshes[obj_id], R, t, K, width, height)
        depth = np.where(hit, z, 0.0).astype(np.float32)
        rgb = None
        if lighting is not None:
            shade = np.clip(255 - (z - z.max()) * -4000, 60, 255).astype(np.uint8)  # nearer: darker
            rgb = np.stack([shade, shade // 2, 255 - shade], axis=-1) * hit[..., None].astype(np.uint8)
        return RenderResult(rgb, depth)

    def render_scene(self, scene, R, t, K, width, height):
        """The scene's depth and instance-index image by ray casting (every
        object and surface as one mesh; each triangle knows its object), colour
        a flat shade of the index."""
        from pvnet_data.generation.scene import SceneRender

        ids, z = raycast_scene(scene, R, t, K, width, height)
        rgb = np.stack([(ids * 37) % 256, (ids * 91) % 256, np.where(z > 0, 128, 0)], -1).astype(np.uint8)
        return SceneRender(rgb, z.astype(np.float32), ids)

    def close(self):
        self.meshes = {}


class RaycastFactory:
    """A picklable factory of :class:`RaycastRenderer` (workers call it)."""

    def __call__(self):
        return RaycastRenderer()
