"""A physically placed scene, as data: what a renderer backend draws for the
``scenes`` part (:mod:`pvnet_data.generation.scenes`), the same for every backend.

A :class:`Scene` is objects (meshes in metres with their world poses and
materials), the room's surfaces (textured planes), lights and ambient light,
world z up, the floor at z = 0. A backend renders it from a camera
(``Renderer.render_scene``) into colour, depth and an instance-index image
(:class:`SceneRender`): each pixel holds ``j + 1`` where ``objects[j]`` is the
nearest surface there, 0 on the room or nothing; no antialiasing, so the
index image is exact.

The pieces drawn from a spec (room, primitives, lights; materials are
:mod:`pvnet_data.generation.materials`'s) are pure functions of a random
generator, so that a scene is a function of its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh

from pvnet_data.generation.materials import Factors, Material
from pvnet_data.geometry import look_at_R_cam_from_obj, make_T

__all__ = ["ROOM_ROUGHNESS", "lamp_power_w", "SceneObject", "SceneSurface", "SceneLight", "Scene", "SceneRender", "room_surfaces",
           "primitive_mesh", "scene_lights"]

#: The roughness of the room's textured surfaces (not metallic, base colour their texture).
ROOM_ROUGHNESS = 0.9


@dataclass(frozen=True, eq=False)
class SceneObject:
    mesh: trimesh.Trimesh  # metres, its own frame
    T_world_from_obj: np.ndarray  # (4, 4)
    material: Material = Material()
    obj_id: int | None = None  # a target's object id; None for distractors
    name: str = ""


@dataclass(frozen=True, eq=False)
class SceneSurface:
    """A plane of the room: a mesh with texture coordinates in world
    coordinates, its texture (RGB uint8, repeated), and whether it glows (the
    ceiling: drawn in its colour, unlit). A PBR material set's maps, where the
    room has one (:class:`~pvnet_data.assets.texture_sets.RoomTexture`):
    ``roughness_map`` and ``metallic_map`` (h, w) uint8, value / 255, each in
    place of its constant; ``normal_map`` (h, w, 3) uint8, tangent space in
    OpenGL's convention (tangent along +u, bitangent along +v)."""

    mesh: trimesh.Trimesh
    texture: np.ndarray
    emissive: bool = False
    roughness: float = ROOM_ROUGHNESS
    roughness_map: np.ndarray | None = None
    normal_map: np.ndarray | None = None
    metallic_map: np.ndarray | None = None

    @property
    def glow(self) -> np.ndarray:
        """An emissive surface's colour, (3,) float64 in [0, 1]: its texture's first texel."""
        return self.texture.reshape(-1, 3)[0].astype(np.float64) / 255.0

    @property
    def factors(self) -> Factors:
        """A lit surface's material: white times its texture, :attr:`roughness`,
        not metallic; a map's factor 1 (the map's value is the surface's)."""
        return Factors(np.ones(4), 1.0 if self.roughness_map is not None else float(self.roughness),
                       1.0 if self.metallic_map is not None else 0.0)


def lamp_power_w(intensity_cd: float) -> float:
    """A point or spot lamp's power in watts from its intensity in candela:
    4 pi cd, the power whose radiance on a diffuse surface is the same
    (Blender's lamps are in watts, pyrender's in candela)."""
    return 4.0 * math.pi * float(intensity_cd)


@dataclass(frozen=True)
class SceneLight:
    """``kind`` 'directional' (``direction`` only: where the light travels) or
    'spot' (at ``position``, aimed along ``direction``, cone of half angle
    ``cone_rad``); ``intensity`` in pyrender's units (lux for directional,
    candela for spot lights): :attr:`power_w` for a backend in watts;
    ``drawn``, how a spot light was drawn (:func:`scene_lights`), for its params."""

    kind: str
    position: np.ndarray
    direction: np.ndarray
    color: np.ndarray
    intensity: float
    cone_rad: float = 0.0
    drawn: dict = field(default_factory=dict, compare=False)

    @property
    def T_world_from_light(self) -> np.ndarray:
        """A pose whose -z axis is the light's direction (pyrender's and OpenGL's convention)."""
        R_cam = look_at_R_cam_from_obj(-np.asarray(self.direction, np.float64))  # OpenCV axes, z along direction
        R_gl = R_cam.T @ np.diag([1.0, -1.0, -1.0])  # OpenGL axes: -z along the direction
        return make_T(R_gl, np.asarray(self.position, np.float64))

    @property
    def power_w(self) -> float:
        """A spot light's power in watts (:func:`lamp_power_w`);
        a directional light's lux, which Blender's sun strength is too."""
        return float(self.intensity) if self.kind == "directional" else lamp_power_w(self.intensity)

    def params(self) -> dict:
        """The light as drawn: kind, position, direction, colour, intensity, cone, and :attr:`drawn`."""
        return {"kind": self.kind, "position": self.position.tolist(), "direction": self.direction.tolist(),
                "color": self.color.tolist(), "intensity": self.intensity, "cone_deg": float(np.degrees(self.cone_rad)),
                **self.drawn}


@dataclass(frozen=True, eq=False)
class Scene:
    key: tuple  # identifies the scene (seed, index): a backend may keep what it uploaded for it
    objects: tuple[SceneObject, ...]
    surfaces: tuple[SceneSurface, ...]
    lights: tuple[SceneLight, ...]
    ambient: np.ndarray = field(default_factory=lambda: np.zeros(3))
    shadows: bool = True
    extent_m: float = 2.0  # the largest distance in the scene, for the camera's depth range

    @property
    def clip_range(self) -> tuple[float, float]:
        """The depth range ``(near, far)`` of a camera anywhere in the scene."""
        return 0.01, 4.0 * self.extent_m + 1.0


@dataclass
class SceneRender:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32, metres along the optical axis, 0 where nothing is
    ids: np.ndarray  # (H, W) int32: j + 1 where objects[j] is seen, 0 elsewhere


def _plane(corners: np.ndarray, uv: np.ndarray) -> trimesh.Trimesh:
    """Two triangles over four corners (counter-clockwise seen from the side
    the plane faces), with texture coordinates."""
    visual = trimesh.visual.TextureVisuals(uv=uv)
    return trimesh.Trimesh(vertices=corners, faces=[[0, 1, 2], [0, 2, 3]], visual=visual, process=False)


def room_surfaces(size_m: float, height_m: float, tile_m: float, texture: np.ndarray,
                  ceiling_color: np.ndarray, maps: dict | None = None) -> tuple[SceneSurface, ...]:
    """The floor and four walls of a square room (centred on the origin, facing
    inwards), one texture repeated every ``tile_m``, and a glowing ceiling;
    ``maps``: a PBR set's :class:`SceneSurface` maps by field name (none: the
    constants), repeated with the texture."""
    h, s = float(height_m), float(size_m) / 2.0
    maps = maps or {}
    floor = np.array([[-s, -s, 0.0], [s, -s, 0.0], [s, s, 0.0], [-s, s, 0.0]])
    surfaces = [SceneSurface(_plane(floor, (floor[:, :2] + s) / tile_m), texture, **maps)]
    for k in range(4):  # walls, each facing the room's centre
        a = np.radians(90.0 * k)
        c, si = np.cos(a), np.sin(a)
        # The wall at distance s along (c, si), seen from inside: left to right is along (si, -c), so that
        # the corners run counter-clockwise seen from the centre (its normal points inwards).
        p0, p1 = np.array([c * s - si * s, si * s + c * s]), np.array([c * s + si * s, si * s - c * s])
        corners = np.array([[*p0, 0.0], [*p1, 0.0], [*p1, h], [*p0, h]])
        uv = np.array([[0.0, 0.0], [2 * s, 0.0], [2 * s, h], [0.0, h]]) / tile_m
        surfaces.append(SceneSurface(_plane(corners, uv), texture, **maps))
    ceiling = np.array([[-s, -s, h], [-s, s, h], [s, s, h], [s, -s, h]])
    glow = np.broadcast_to(np.clip(np.asarray(ceiling_color) * 255.0 + 0.5, 0, 255).astype(np.uint8), (2, 2, 3))
    surfaces.append(SceneSurface(_plane(ceiling, np.array([[0, 0], [0, 1], [1, 1], [1, 0]], float)),
                                 np.ascontiguousarray(glow), emissive=True))
    return tuple(surfaces)


PRIMITIVES = ("box", "cylinder", "sphere", "cone")


def primitive_mesh(rng: np.random.Generator, size_range) -> tuple[trimesh.Trimesh, str, dict]:
    """A random primitive (box, cylinder, sphere or cone) about ``size_range``
    metres across, of one random colour; its name; and its draw, as a
    scene's params record it (the kind, its sizes in metres, its colour)."""
    kind = PRIMITIVES[int(rng.integers(len(PRIMITIVES)))]
    size = rng.uniform(*size_range, size=3)
    if kind == "box":
        mesh = trimesh.creation.box(extents=size)
        sizes = {"extents_m": size.tolist()}
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=size[0] / 2, height=size[2], sections=24)
        sizes = {"radius_m": float(size[0] / 2), "height_m": float(size[2])}
    elif kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0] / 2)
        sizes = {"radius_m": float(size[0] / 2)}
    else:
        mesh = trimesh.creation.cone(radius=size[0] / 2, height=size[2], sections=24)
        sizes = {"radius_m": float(size[0] / 2), "height_m": float(size[2])}
    color = np.append(rng.integers(30, 256, size=3), 255).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(color, (len(mesh.vertices), 1)))
    return mesh, kind, {"primitive": kind, **sizes, "color": color[:3].tolist()}


def scene_lights(rng: np.random.Generator, spec, poi: np.ndarray) -> tuple[tuple[SceneLight, ...], np.ndarray]:
    """The lights of a scene from a :class:`pvnet_data.spec.scenes.SceneLightsSpec`:
    the ceiling's (a directional light straight down), and spot lights on a shell
    around ``poi`` aimed at it, each giving it an irradiance drawn from
    ``spot_intensity``; and the ambient light."""
    color = rng.uniform(*spec.ceiling_color, size=3)
    lights = [SceneLight("directional", np.asarray(poi, float) + [0.0, 0.0, 1.0], np.array([0.0, 0.0, -1.0]), color,
                         float(rng.uniform(*spec.ceiling_intensity)))]
    for _ in range(int(rng.integers(spec.spots[0], spec.spots[1] + 1))):
        el = np.radians(rng.uniform(*spec.spot_elevation_deg))
        az = rng.uniform(0.0, 2.0 * np.pi)
        d = float(rng.uniform(*spec.spot_distance_m))
        offset = d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        light_color = np.clip(1.0 - rng.uniform(0.0, 0.2, size=3), 0.0, 1.0)
        irradiance = float(rng.uniform(*spec.spot_intensity))
        drawn = {"distance_m": d, "elevation_deg": float(np.degrees(el)), "azimuth_deg": float(np.degrees(az)),
                 "irradiance": irradiance}
        lights.append(SceneLight("spot", np.asarray(poi, float) + offset, -offset / d, light_color,
                                 float(irradiance * d * d), float(np.radians(spec.spot_cone_deg)), drawn))
    return tuple(lights), np.full(3, rng.uniform(*spec.ambient))
