"""Truncation's window arithmetic, pure (no renderer): the share of a
silhouette inside every window, by a summed-area table, against counting."""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data.generation.truncation import in_window_fractions


def test_in_window_fractions_by_summed_area_table():
    rng = np.random.default_rng(0)
    sil = rng.random((13, 17)) > 0.5
    frac, X0, Y0 = in_window_fractions(sil, 40, 30, 5, 4)
    for (j, i) in [(0, 0), (3, 7), (frac.shape[0] - 1, frac.shape[1] - 1), (10, 2)]:
        X, Y = X0 + i, Y0 + j
        canvas = np.zeros((100, 100), bool)
        canvas[30:43, 40:57] = sil
        assert frac[j, i] == pytest.approx(canvas[Y:Y + 4, X:X + 5].sum() / sil.sum())
