"""Materials (pvnet_data/generation/materials.py): the rule by which a
material applies to a mesh's own factors, on numbers worked out here; the
draws within their ranges; and, rendered, material ranges for renders and
composites change colours only, and at their defaults nothing at all."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from pvnet_data import open_dataset
from pvnet_data.generation.materials import Factors, Material, apply_material, draw_material, texture_bytes
from pvnet_data.spec import load_spec, spec_hash
from pvnet_data.spec.scenes import MaterialSpec

JITTER = {"color_jitter": 0.6, "roughness": [0.0, 0.1], "metallic": [0.9, 1.0]}


def test_a_material_scales_the_base_colour_and_sets_roughness_and_metallic():
    own = Factors(np.array([0.5, 0.25, 0.8, 0.6]), 0.7, 0.2)
    f = Material((1.5, 2.0, 1.5), 0.1, None).apply(own)
    np.testing.assert_allclose(f.base_color, [0.75, 0.5, 1.0, 0.6])  # 0.8 x 1.5 clipped to 1; alpha kept
    assert (f.roughness, f.metallic) == (0.1, 0.2)
    assert own.base_color.tolist() == [0.5, 0.25, 0.8, 0.6]  # the mesh's own is left as it was
    f = Material((0.0, 1.0, 1.0), None, 1.0).apply(own)
    assert f.base_color.tolist() == [0.0, 0.25, 0.8, 0.6] and (f.roughness, f.metallic) == (0.7, 1.0)
    assert apply_material(None, own) is own
    assert Material().apply(own).base_color.tolist() == own.base_color.tolist()
    assert f.params() == {"base_color": [0.0, 0.25, 0.8], "roughness": 0.7, "metallic": 1.0}
    assert Material((1.0, 2.0, 3.0), 0.5).params() == {"color_scale": [1.0, 2.0, 3.0], "roughness": 0.5,
                                                       "metallic": None}


def test_a_mesh_s_own_factors_default_as_gltf_says():
    """glTF 2.0: base colour factor white, roughness and metallic 1, where the material sets none."""
    f = Factors.of(SimpleNamespace(baseColorFactor=[0.2, 0.4, 0.6, 1.0], roughnessFactor=0.3, metallicFactor=0.0))
    assert (f.base_color.tolist(), f.roughness, f.metallic) == ([0.2, 0.4, 0.6, 1.0], 0.3, 0.0)
    assert f.base_color.dtype == np.float64
    for material in (SimpleNamespace(), SimpleNamespace(baseColorFactor=None, roughnessFactor=None,
                                                        metallicFactor=None)):
        f = Factors.of(material)
        assert (f.base_color.tolist(), f.roughness, f.metallic) == ([1.0] * 4, 1.0, 1.0)


def test_textures_are_uploaded_as_bytes():
    b = np.array([[0, 127, 255]], np.uint8)
    assert texture_bytes(b) is b
    np.testing.assert_array_equal(texture_bytes(np.array([[0.0, 0.5, 1.0, 0.002]])), [[0, 128, 255, 1]])
    np.testing.assert_array_equal(texture_bytes(np.array([[0.0, 127.6, 254.4, 300.0]])), [[0, 128, 254, 255]])


def test_draws_stay_in_their_ranges_and_default_to_the_mesh_s_own():
    assert draw_material(np.random.default_rng(0), MaterialSpec()) == Material()
    spec = MaterialSpec(color_jitter=0.3, roughness=(0.2, 0.4), metallic=(0.5, 0.6))
    for seed in range(20):
        m = draw_material(np.random.default_rng(seed), spec)
        assert all(0.7 <= c <= 1.3 for c in m.color_scale) and 0.2 <= m.roughness <= 0.4 <= 0.5 <= m.metallic <= 0.6
        assert m == draw_material(np.random.default_rng(seed), spec)  # a function of the generator alone


@pytest.mark.gl
def test_materials_change_the_colours_and_nothing_else(make_dataset):
    plain = open_dataset(make_dataset("plain"))
    varied = open_dataset(make_dataset("varied", **{"renders.materials": JITTER}))
    differing = 0
    for i in range(len(plain)):
        a, b = plain[i], varied[i]
        np.testing.assert_array_equal(a["mask"], b["mask"])
        np.testing.assert_array_equal(a["depth"], b["depth"])
        assert a["params"]["view"] == b["params"]["view"] and a["params"]["lighting"] == b["params"]["lighting"]
        m = b["params"]["material"]
        assert all(0.4 <= c <= 1.6 for c in m["color_scale"]) and 0 <= m["roughness"] <= 0.1 <= 0.9 <= m["metallic"]
        on = a["mask"] > 0
        differing += int(np.count_nonzero(np.any(a["rgb"][on] != b["rgb"][on], axis=-1)))
        np.testing.assert_array_equal(a["rgb"][~on], b["rgb"][~on])  # the background is the same photo
    assert differing > 0 and "material" not in plain[0]["params"]


def test_default_materials_keep_the_spec_hash(write_spec):
    plain = load_spec(write_spec())
    explicit = load_spec(write_spec("explicit.yaml", **{"renders.materials": {"color_jitter": 0.0}}))
    varied = load_spec(write_spec("varied.yaml", **{"renders.materials": JITTER}))
    assert spec_hash(plain, {}) == spec_hash(explicit, {}) != spec_hash(varied, {})
