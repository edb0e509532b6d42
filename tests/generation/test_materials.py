"""Material ranges for renders and composites: they change colours only, and
at their defaults nothing at all."""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data import open_dataset
from pvnet_data.spec import load_spec, spec_hash

pytestmark = pytest.mark.gl

JITTER = {"color_jitter": 0.6, "roughness": [0.0, 0.1], "metallic": [0.9, 1.0]}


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
