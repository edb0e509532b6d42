"""PBR material sets for the tests, written as cc_textures (ambientCG) names
their files: ``NAME/NAME_2K_Color.png`` and its other maps, each flat."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def write_set(folder: Path, name: str, color=(200, 60, 40), roughness=None, normal=None, normal_word="NormalGL",
              metallic=None, extra=("Displacement",), size=32) -> Path:
    """A material set under ``folder``: flat maps of the given values (colour
    and normal as RGB, roughness and metallic as 0 to 255), PNG; None: no such
    map; ``extra``: maps no renderer uses (a flat 128). Returns its folder."""
    d = Path(folder) / name
    d.mkdir(parents=True, exist_ok=True)
    for word, value in (("Color", color), ("Roughness", roughness), (normal_word, normal), ("Metalness", metallic),
                        *((w, 128) for w in extra)):
        if value is None:
            continue
        image = (np.full((size, size, 3), value[::-1], np.uint8) if np.ndim(value) else
                 np.full((size, size), value, np.uint8))
        assert cv2.imwrite(str(d / f"{name}_2K_{word}.png"), image)
    return d


#: The camera of :func:`look_at_floor`: at ``EYE``, looking at ``AT`` on the floor (from y < 0, down).
EYE, AT = np.array([0.0, -1.0, 1.0]), np.array([0.0, 0.2, 0.0])


def pbr_scene(tmp_path, key, lights, ambient=0.0, folder=None, roughness=None, roughness_value=None,
              ceiling=(1.0, 1.0, 1.0), **maps):
    """A 3 x 2 m room, no objects, textured from the set written with
    ``maps`` (:func:`write_set`'s; its roughness map ``roughness_value``)
    under ``tmp_path``, or from ``folder`` (images or sets), drawn as
    ``dress_scene`` draws it (64 px); ``roughness``: the surfaces' constant
    (None: the room's own); ``ceiling``: its glow (which lights the room in
    Cycles, not in pyrender); the scene's key is ``("pbr", key)``."""
    import dataclasses

    from pvnet_data.assets.texture_sets import draw_room_texture, room_textures
    from pvnet_data.generation.scene import Scene, room_surfaces

    if folder is None:
        folder = Path(tmp_path) / f"set_{key}"
        write_set(folder, "Mat001", roughness=roughness_value, **maps)
    room = draw_room_texture(room_textures(folder), np.random.default_rng(0), 64)
    with_maps = {f"{k}_map": getattr(room, k) for k in ("roughness", "normal", "metallic")
                 if getattr(room, k) is not None}
    surfaces = room_surfaces(3.0, 2.0, 0.5, room.color, np.asarray(ceiling, float), with_maps)
    if roughness is not None:
        surfaces = tuple(s if s.emissive else dataclasses.replace(s, roughness=roughness) for s in surfaces)
    return Scene(("pbr", key), (), surfaces, tuple(lights), np.full(3, ambient), shadows=False, extent_m=4.0)


def look_at_floor(renderer, K, width, height, scene):
    """``scene`` from :data:`EYE`: ``(rgb as int32, floor)``, ``floor`` the
    pixels whose depth puts them on the floor (z = 0 in the world)."""
    from pvnet_data.geometry import look_at_R_cam_from_obj

    d = (EYE - AT) / np.linalg.norm(EYE - AT)
    R = look_at_R_cam_from_obj(d)
    out = renderer.render_scene(scene, R, -R @ EYE, K, width, height)
    v, u = np.mgrid[0:height, 0:width]
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    world = (rays * out.depth[..., None]) @ R + EYE  # X_world = R^T X_cam + eye
    floor = (out.depth > 0) & (np.abs(world[..., 2]) < 2e-3)
    assert floor.sum() > 0.3 * width * height
    return out.rgb.astype(np.int32), floor


def sun(direction, intensity=3.0):
    """A white directional light travelling along ``direction``."""
    from pvnet_data.generation.scene import SceneLight

    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    return SceneLight("directional", np.array([0.0, 0.0, 1.9]), direction, np.ones(3), intensity)


def normal_rgb(n) -> tuple:
    """A tangent-space normal (x along +u, y along +v, z out) as a normal map's RGB."""
    n = np.asarray(n, float) / np.linalg.norm(n)
    return tuple(int(v) for v in np.rint((n + 1) / 2 * 255))
