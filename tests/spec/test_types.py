"""The spec's building blocks (pvnet_data.spec.types): a frozen model that
refuses unknown keys, and a checked ``[lo, hi]`` range."""

from __future__ import annotations

import pydantic
import pytest

from pvnet_data.spec.types import _Frozen, _range


class Probe(_Frozen):
    span: _range(0, 10) = (1.0, 2.0)
    steps: _range(1, 5, integer=True) = (1, 1)
    free: _range() = (0.0, 0.0)


@pytest.mark.parametrize("value, words", [
    ((3, 2), "expected two numbers lo <= hi, got [3.0, 2.0]"),
    ((-1, 2), "expected values >= 0, got [-1.0, 2.0]"),
    ((1, 11), "expected values <= 10, got [1.0, 11.0]"),
    ((1,), "expected two numbers [lo, hi], got (1,)"),
    (5, "expected two numbers [lo, hi], got 5"),
    ((1, 2, 3), "expected two numbers [lo, hi], got (1, 2, 3)"),
])
def test_a_range_refuses_what_is_not_lo_le_hi_inside_its_bounds(value, words):
    with pytest.raises(pydantic.ValidationError) as e:
        Probe(span=value)
    assert words in str(e.value)


def test_a_range_keeps_its_ends_and_its_kind():
    p = Probe(span=[0, 10], steps=[2, 5], free=(-1e9, 1e9))
    assert p.span == (0.0, 10.0) and p.steps == (2, 5) and p.free == (-1e9, 1e9)
    assert Probe(span=(4, 4)).span == (4.0, 4.0)  # lo == hi: one value
    with pytest.raises(pydantic.ValidationError):
        Probe(steps=(1.5, 2))  # integer ranges take integers


def test_a_frozen_model_refuses_unknown_keys_and_changes():
    with pytest.raises(pydantic.ValidationError, match="Extra inputs are not permitted"):
        Probe(spam=1)
    p = Probe()
    with pytest.raises(pydantic.ValidationError, match="Instance is frozen"):
        p.span = (0, 1)


def test_an_unknown_key_in_a_spec_is_named(named_both_ways):
    named_both_ways("renders.bogus=1", "renders.bogus", "unknown key")
