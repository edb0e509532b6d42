"""Rendering by tile (pvnet_data/generation/tiles.py) against a full frame:
a renderer that ray-casts a sphere exactly (written here) draws the same
pixels through the tile's shifted K as through the image's, and the whole
silhouette counts what lies outside the image as a larger frame sees it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pvnet_data.assets.models import load_model
from pvnet_data.errors import PvnetDataError
from pvnet_data.generation.renderer import RenderResult
from pvnet_data.generation.tiles import (TILE_SIZES, render_object, render_tile, spec_renderer, whole_silhouette,
                                        whole_silhouettes)
from pvnet_data.geometry import shift_K

W, H = 160, 120
K = np.array([[150.0, 0.0, 79.5], [0.0, 150.0, 59.5], [0.0, 0.0, 1.0]])
RADIUS = 0.05


class SphereCaster:
    """A renderer of one sphere (radius :data:`RADIUS` at the model's origin) by exact ray casting at pixel centres."""

    def __init__(self):
        self.calls = []

    def render(self, obj_id, R, t, K, width, height, lighting, material=None):
        self.calls.append((width, height, np.array(K)))
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # z = 1: depth is the ray parameter
        c = np.asarray(t, np.float64).reshape(3)  # the sphere's centre in the camera frame
        a, b = np.einsum("hwk,hwk->hw", rays, rays), rays @ c
        disc = b ** 2 - a * (c @ c - RADIUS ** 2)
        depth = np.where(disc >= 0, (b - np.sqrt(np.maximum(disc, 0))) / a, 0.0).astype(np.float32)
        rgb = None if lighting is None else np.where((depth > 0)[..., None], 200, 0).astype(np.uint8)
        return RenderResult(rgb, depth)


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    path = tmp_path_factory.mktemp("sphere") / "sphere.ply"
    trimesh.creation.icosphere(3, RADIUS).export(path)
    return load_model(path, "m", obj_id=3, keypoint_count=4, surface_samples=500)


def _pose(center_cam):
    return np.eye(3), np.asarray(center_cam, np.float64)


def test_a_tile_draws_the_pixels_of_the_full_frame(sphere):
    caster = SphereCaster()
    R, t = _pose([0.03, -0.02, 0.6])
    out = render_object(caster, sphere, R, t, K, W, H, lighting=object())
    tile = caster.calls[-1][0]
    assert tile in TILE_SIZES and tile < W and caster.calls[-1][1] == tile
    full = caster.render(3, R, t, K, W, H, None)
    np.testing.assert_array_equal(out.silhouette.full(), full.mask)
    np.testing.assert_allclose(out.depth.full(), full.depth, atol=1e-6)
    assert out.px_count_all == int(full.mask.sum()) and out.rgb.full()[full.mask].min() == 200


def test_the_whole_silhouette_counts_what_lies_outside_the_image(sphere):
    caster = SphereCaster()
    R, t = _pose([-0.27, 0.0, 0.6])  # the centre projects 12 px left of the image: most of it outside
    out = render_object(caster, sphere, R, t, K, W, H, lighting=None)
    pad = 40
    big = caster.render(3, R, t, shift_K(K, -pad, -pad), W + 2 * pad, H + 2 * pad, None).mask  # a larger frame
    ys, xs = np.nonzero(big)
    assert out.px_count_all == int(big.sum()) > out.silhouette.count > 0
    assert out.bbox_obj == [xs.min() - pad, ys.min() - pad, xs.max() - xs.min(), ys.max() - ys.min()]
    np.testing.assert_array_equal(out.silhouette.full(), big[pad:pad + H, pad:pad + W])
    whole = whole_silhouette(caster, sphere, R, t, K)
    assert whole.count == out.px_count_all and whole.x < 0


def test_no_tile_for_an_unbounded_projection(sphere):
    caster = SphereCaster()
    R, t = _pose([0.0, 0.0, 0.02])  # the camera inside the sphere's hull: no window
    assert render_tile(caster, sphere, R, t, K, None) is None and whole_silhouette(caster, sphere, R, t, K) is None
    assert caster.calls == []
    out = render_object(caster, sphere, R, t, K, W, H, lighting=None)  # the full frame instead
    assert caster.calls[-1][:2] == (W, H) and out.silhouette.shape == (H, W)
    assert out.px_count_all == out.silhouette.count  # as far as the image sees it


class SceneSphereCaster(SphereCaster):
    """The caster with a scene's own silhouettes: the sphere drawn as ``render``
    draws it (asked for the tile's K and size), except for objects it says it
    cannot draw there (None: the caller falls back to ``render``)."""

    def __init__(self, cannot=()):
        super().__init__()
        self.cannot, self.in_scene = set(cannot), []

    def render_scene_silhouette(self, scene, j, R, t, K, width, height):
        if j in self.cannot:
            return None
        self.in_scene.append((j, width, height, np.array(K)))
        return SphereCaster.render(self, 3, R, t, K, width, height, None)


def test_whole_silhouettes_in_the_scene_are_those_of_renders_alone(sphere):
    """The numbers of whole_silhouettes, through the scene's own silhouettes or
    falling back to render_object, are render_object's: in the image, reaching
    out of it, and without a tile (the camera inside the hull)."""
    poses = [_pose([0.03, -0.02, 0.6]), _pose([-0.27, 0.0, 0.6]), _pose([0.0, 0.0, 0.02]), _pose([0.1, 0.05, 0.4])]
    targets = [(j, sphere, R, t) for j, (R, t) in enumerate(poses)]
    want = [(o.px_count_all, o.bbox_obj) for o in (render_object(SphereCaster(), sphere, R, t, K, W, H, None)
                                                   for R, t in poses)]
    caster = SceneSphereCaster(cannot={3})
    assert whole_silhouettes(caster, "the scene", targets, K, W, H) == want
    assert [c[0] for c in caster.in_scene] == [0, 1]  # 2 has no tile, 3 the renderer cannot draw in the scene
    assert len(caster.calls) == 4 and caster.calls[2][:2] == (W, H)  # draws: 0, 1 in the scene, 2 in full, 3 tiled
    j, tile, _, K_tile = caster.in_scene[1]
    assert tile in TILE_SIZES and np.array_equal(K_tile, shift_K(K, *render_tile(SphereCaster(), sphere, *poses[1], K,
                                                                                  None)[1:]))
    assert whole_silhouettes(SphereCaster(), "the scene", targets, K, W, H) == want  # no scene silhouettes at all


def test_the_factory_must_be_made_for_the_spec():
    class Spec:
        class renders:
            renderer, shading = "pyrender", "phong"

    class Factory:
        backend, shading = "pyrender", "pbr"

        def __call__(self):
            return "made"

    with pytest.raises(PvnetDataError, match="renders with pyrender and pbr shading"):
        spec_renderer(Factory(), Spec)
    Factory.shading = "phong"
    assert spec_renderer(Factory(), Spec) == "made"
