"""Sampling (pvnet_data.generation.sampling): view directions are uniform by
area (statistical tests that a wrong sampler fails), and a sample's draws
depend on its seed, part and index alone."""

from __future__ import annotations

import numpy as np
from scipy import stats

from pvnet_data.generation.sampling import sample_directions


def uniform_on_band(d, el_lo, el_hi, az_lo=0.0, az_hi=360.0):
    """p-values that z = sin(elevation) and the azimuth are uniform on their ranges
    (Archimedes: equal-area bands have equal z-extent)."""
    z = d[:, 2]
    az = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 360.0
    lo, hi = np.sin(np.radians([el_lo, el_hi]))
    p_z = stats.kstest(z, stats.uniform(loc=lo, scale=hi - lo).cdf).pvalue
    p_az = stats.kstest(az, stats.uniform(loc=az_lo, scale=az_hi - az_lo).cdf).pvalue
    return p_z, p_az


def test_full_sphere_is_uniform():
    d, _, _ = sample_directions(np.random.default_rng(0), 20000)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    p_z, p_az = uniform_on_band(d, -90, 90)
    assert p_z > 1e-3 and p_az > 1e-3
    assert np.abs(d.mean(axis=0)).max() < 0.02  # no preferred direction
    # Equal-area cells (8 z-bands x 16 azimuth sectors) hold equal counts.
    z_bin = np.minimum(((d[:, 2] + 1) / 2 * 8).astype(int), 7)
    a_bin = (((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * 16).astype(int)) % 16
    counts = np.bincount(z_bin * 16 + a_bin, minlength=128)
    assert stats.chisquare(counts).pvalue > 1e-3


def test_upper_hemisphere_band():
    d, el, az = sample_directions(np.random.default_rng(1), 20000, (0, 90), (0, 360))
    assert el.min() >= 0 and d[:, 2].min() >= 0
    p_z, p_az = uniform_on_band(d, 0, 90)
    assert p_z > 1e-3 and p_az > 1e-3


def test_the_test_rejects_elevation_uniform_in_degrees():
    # The naive sampler (elevation uniform in degrees) crowds the poles.
    rng = np.random.default_rng(2)
    el = np.radians(rng.uniform(-90, 90, 20000))
    az = rng.uniform(0, 2 * np.pi, 20000)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
    p_z, _ = uniform_on_band(d, -90, 90)
    assert p_z < 1e-6


def test_a_samples_draws_depend_on_its_seed_part_and_index_alone():
    """What lets any worker make any sample in any order: sample i's view is
    the same drawn first, last or alone, and another index, part, seed or pool
    entry draws another one (no two streams coincide)."""
    from pvnet_data.generation.sampling import PART_KEYS, pool_rng, sample_rng

    def view(rng):
        return sample_directions(rng, 1)[0][0]

    forward = [view(sample_rng(5, "renders", i)) for i in range(50)]
    backward = {i: view(sample_rng(5, "renders", i)) for i in reversed(range(50))}
    assert all(np.array_equal(forward[i], backward[i]) for i in range(50))
    streams = [view(sample_rng(seed, part, i)) for seed in (5, 6) for part in PART_KEYS for i in range(20)]
    streams += [view(pool_rng(5, b, 1, e)) for b in range(3) for e in range(5)]
    distinct = {tuple(np.round(d, 12)) for d in streams}
    assert len(distinct) == len(streams)
