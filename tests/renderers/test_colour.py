"""The sRGB transfer curve (renderers/colour.py) against the IEC 61966-2-1
formula written out here, at its break points and ends; the two ways invert
each other on every byte. No OpenGL."""

from __future__ import annotations

import numpy as np

from pvnet_data.renderers.colour import linear_to_srgb8, srgb_to_linear


def _decode(byte: int) -> float:
    c = byte / 255.0
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def test_decoding_is_the_standard_curve():
    codes = np.arange(256, dtype=np.uint8)
    want = np.array([_decode(int(b)) for b in codes])
    got = srgb_to_linear(np.stack([codes] * 3, axis=-1))
    assert got.shape == (256, 3)
    np.testing.assert_allclose(got[:, 0], want, rtol=1e-12, atol=0)
    assert got[0, 0] == 0.0 and got[255, 0] == 1.0
    assert abs(srgb_to_linear(np.array([[10, 11, 128]]))[0, 2] - 0.2158605) < 1e-6  # the tables' mid grey
    assert srgb_to_linear(np.zeros((2, 2, 4), np.uint8)).shape == (2, 2, 3)  # alpha dropped


def test_encoding_rounds_to_the_nearest_byte_and_clips():
    lin = np.array([-0.5, 0.0, 0.0031308, 0.2158605, 0.5, 1.0, 3.0])
    s = np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.clip(lin, 0, None) ** (1 / 2.4) - 0.055)
    want = np.clip(np.floor(s * 255.0 + 0.5), 0, 255)
    got = linear_to_srgb8(lin)
    assert got.dtype == np.uint8
    np.testing.assert_array_equal(got, [0, 0, 10, 128, 188, 255, 255])
    np.testing.assert_array_equal(got, want)


def test_every_byte_comes_back():
    codes = np.arange(256, dtype=np.uint8)
    np.testing.assert_array_equal(linear_to_srgb8(srgb_to_linear(np.stack([codes] * 3, -1))), np.stack([codes] * 3, -1))
