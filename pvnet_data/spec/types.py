"""The building blocks of the spec's types: a frozen model that refuses
unknown keys, and a checked ``[lo, hi]`` range."""

from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict

__all__ = ["_Frozen", "_range"]


def _range(lo_bound: float | None = None, hi_bound: float | None = None, integer: bool = False):
    """A ``[lo, hi]`` pair with ``lo <= hi`` inside optional bounds."""

    def check(v):
        lo, hi = v
        if lo > hi:
            raise ValueError(f"expected two numbers lo <= hi, got [{lo}, {hi}]")
        if lo_bound is not None and lo < lo_bound:
            raise ValueError(f"expected values >= {lo_bound}, got [{lo}, {hi}]")
        if hi_bound is not None and hi > hi_bound:
            raise ValueError(f"expected values <= {hi_bound}, got [{lo}, {hi}]")
        return v

    def shape(v):
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise ValueError(f"expected two numbers [lo, hi], got {v!r}")
        return v

    kind = tuple[int, int] if integer else tuple[float, float]
    return Annotated[kind, BeforeValidator(shape), AfterValidator(check)]


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)
