"""One object on pyrender (renderers/pyrender_renderer.py): a material holds
for its render only, every pixel of the mask is where a ray cast puts it, the
depth range never cuts the object, and the lamps light it from where they are
in the camera frame (OSMesa)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pvnet_data.generation.materials import Material
from pvnet_data.generation.sampling import Lighting, PointLight
from pvnet_data.geometry import look_at_R_cam_from_obj
from pvnet_data.renderers import create_renderer

from raycast import raycast

pytestmark = pytest.mark.gl

W, H = 80, 64
K = np.array([[110.0, 0.0, 39.5], [0.0, 110.0, 31.5], [0.0, 0.0, 1.0]])


def _box():
    mesh = trimesh.creation.box((0.1, 0.06, 0.04))
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile([200, 150, 100, 255], (len(mesh.vertices), 1)))
    return mesh


@pytest.fixture(scope="module")
def renderer():
    r = create_renderer("osmesa", 1)
    r.add_object(5, _box())
    yield r
    r.close()


def _pose(distance=0.25):
    d = np.array([0.4, -0.5, 0.75])
    d /= np.linalg.norm(d)
    R = look_at_R_cam_from_obj(d)
    return R, -R @ (d * distance)


def test_the_mask_and_depth_are_a_ray_cast_s_at_any_distance(renderer):
    for distance in (0.09, 0.25, 1.5):  # nearly touching the camera to far away: the range cuts nothing
        R, t = _pose(distance)
        out = renderer.render(5, R, t, K, W, H, None)
        hit, z = raycast(_box(), R, t, K, W, H)
        assert out.rgb is None and hit.any()
        assert np.count_nonzero(out.mask != hit) <= 2
        both = out.mask & hit
        np.testing.assert_allclose(out.depth[both], z[both], rtol=1e-4)


def test_a_material_holds_for_its_render_only(renderer):
    R, t = _pose()
    lighting = Lighting((PointLight(np.array([0.1, -0.2, 0.0]), np.ones(3), 0.5),), np.full(3, 0.3))
    plain = renderer.render(5, R, t, K, W, H, lighting)
    dark = renderer.render(5, R, t, K, W, H, lighting, Material((0.25, 0.25, 0.25), 1.0, 0.0))
    again = renderer.render(5, R, t, K, W, H, lighting)
    np.testing.assert_array_equal(again.rgb, plain.rgb)
    np.testing.assert_array_equal(dark.depth, plain.depth)  # a material changes colours only
    on = plain.mask
    assert dark.rgb[on].astype(int).sum() < 0.6 * plain.rgb[on].astype(int).sum()


def test_a_lamp_lights_the_side_it_is_on(renderer):
    """The lamp is placed from the camera frame into the object's: one on the camera's left brightens the
    object's left half more than one on its right does."""
    R, t = _pose()
    centre = t  # the object's centre in the camera frame
    left = Lighting((PointLight(centre + [-0.3, 0.0, -0.1], np.ones(3), 0.3),), np.zeros(3))
    right = Lighting((PointLight(centre + [0.3, 0.0, -0.1], np.ones(3), 0.3),), np.zeros(3))
    a = renderer.render(5, R, t, K, W, H, left).rgb.astype(int).sum(-1)
    b = renderer.render(5, R, t, K, W, H, right).rgb.astype(int).sum(-1)
    half = W // 2
    assert a[:, :half].sum() - b[:, :half].sum() > 0 and b[:, half:].sum() - a[:, half:].sum() > 0


def test_skew_is_refused(renderer):
    R, t = _pose()
    skewed = K.copy()
    skewed[0, 1] = 1.0
    with pytest.raises(ValueError, match="no skew"):
        renderer.render(5, R, t, skewed, W, H, None)
