"""The ``composites:`` section (pvnet_data.spec.composites): each bad field is
named; what cut instances cannot do (a depth order, a pool) is refused; the
occlusion mode follows the source."""

from __future__ import annotations

import pytest

from pvnet_data.errors import SpecError
from pvnet_data.spec import CompositeSpec, load_spec


@pytest.mark.parametrize("override, field, words", [
    ("composites={instances: [1, 2]}", "composites.count", "missing required field"),
    ("composites={count: 2, instances: [0, 2]}", "composites.instances", ">= 1"),
    ("composites={count: 2, blending: []}", "composites.blending", "expected at least one of none, gaussian"),
    ("composites={count: 2, blending: [sharpen]}", "composites.blending[0]", "'none', 'gaussian', 'box'"),
    ("composites={count: 2, below_min: keep}", "composites.below_min", "'redraw' or 'drop'"),
    ("composites={count: 2, distractors: {count: [0, 17]}}", "composites.distractors.count", "<= 16"),
    ("composites={count: 2, pool: {uses: 0}}", "composites.pool.uses", "greater than or equal to 1"),
])
def test_bad_fields_are_named(named_both_ways, override, field, words):
    named_both_ways(override, field, words)


@pytest.mark.parametrize("section, words", [
    ({"count": 2, "source": "elsewhere", "occlusion": "depth"}, "occlusion: depth needs rendered instances"),
    ({"count": 2, "source": "elsewhere", "pool": {}}, "pool: needs rendered instances"),
])
def test_cut_instances_have_no_depth_order_and_no_pool(write_spec, section, words):
    with pytest.raises(SpecError, match=words):
        load_spec(write_spec(composites=section))


@pytest.mark.parametrize("source, occlusion, mode", [
    ("render", None, "depth"), ("elsewhere", None, "random"), ("render", "random", "random"),
    ("render", "depth", "depth"),
])
def test_the_occlusion_mode_follows_the_source_unless_given(source, occlusion, mode):
    assert CompositeSpec(count=1, source=source, occlusion=occlusion).occlusion_mode == mode
