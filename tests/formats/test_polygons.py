"""Masks as polygons (pvnet_data.formats.polygons), pure numpy and OpenCV:
filled by the even-odd rule at COCO's pixel centres (u + 1/2, v + 1/2), a
point-in-polygon test written here, each polygon gives back its mask exactly,
holes and pieces included; truncated to integers, the vertices are the mask's
own pixels; the shoelace area of shapes whose area is known."""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data.formats.polygons import mask_polygons, polygon_area, single_polygon


def even_odd_fill(polygons: list[np.ndarray], shape) -> np.ndarray:
    """The pixels whose centre a ray to +x crosses an odd number of edges of, over all polygons."""
    H, W = shape
    ys, xs = np.mgrid[0:H, 0:W]
    px, py = xs.ravel() + 0.5, ys.ravel() + 0.5
    inside = np.zeros(px.shape, bool)
    for poly in polygons:
        x0, y0 = poly[:, 0], poly[:, 1]
        x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
        for a, b, c, d in zip(x0, y0, x1, y1):
            if b == d:
                continue
            crosses = ((b > py) != (d > py)) & (px < a + (py - b) * (c - a) / (d - b))
            inside ^= crosses
    return inside.reshape(H, W)


def _masks():
    rect = np.zeros((9, 12), bool)
    rect[2:6, 3:10] = True
    one = np.zeros((5, 5), bool)
    one[2, 3] = True
    ell = np.zeros((10, 10), bool)
    ell[1:9, 1:4] = True
    ell[6:9, 1:9] = True
    ring = np.zeros((12, 12), bool)
    ring[1:11, 1:11] = True
    ring[4:7, 5:8] = False  # a hole: another instance in front
    two = np.zeros((10, 14), bool)
    two[1:4, 1:5] = True
    two[6:9, 8:13] = True
    blob = np.random.default_rng(0).random((24, 24)) < 0.45  # many pieces, holes and diagonal touches
    return {"rect": rect, "one pixel": one, "L": ell, "ring": ring, "two pieces": two, "blob": blob}


@pytest.mark.parametrize("name", list(_masks()))
def test_the_polygons_fill_back_to_the_mask(name):
    mask = _masks()[name]
    polygons = mask_polygons(mask)
    np.testing.assert_array_equal(even_odd_fill(polygons, mask.shape), mask)
    for poly in polygons:
        cols, rows = poly[:, 0].astype(int), poly[:, 1].astype(int)
        assert mask[rows, cols].all()  # truncated vertices are edge pixels of the mask


def test_a_single_pixel_has_four_vertices_a_quarter_pixel_inside_its_edges():
    mask = _masks()["one pixel"]
    (poly,) = mask_polygons(mask)
    assert sorted(map(tuple, poly)) == [(3.25, 2.25), (3.25, 2.75), (3.75, 2.25), (3.75, 2.75)]


def test_an_empty_mask_has_no_polygon():
    assert mask_polygons(np.zeros((4, 4), bool)) == []
    with pytest.raises(ValueError, match="no polygon to join"):
        single_polygon([])


def test_one_polygon_joins_the_pieces_and_fills_back_to_them():
    mask = _masks()["two pieces"]
    joined, dropped = single_polygon(mask_polygons(mask))
    assert dropped == 0
    np.testing.assert_array_equal(even_odd_fill([joined], mask.shape), mask)


def test_a_piece_smaller_than_its_cut_is_left_out():
    mask = np.zeros((40, 40), bool)
    mask[2:20, 2:20] = True
    mask[37, 37] = True  # one pixel, far away: its cut would paint more pixels than it has
    joined, dropped = single_polygon(mask_polygons(mask))
    assert dropped == 1
    big = mask.copy()
    big[37, 37] = False
    np.testing.assert_array_equal(even_odd_fill([joined], mask.shape), big)


@pytest.mark.parametrize("poly, area", [
    ([[0, 0], [3, 0], [3, 2], [0, 2]], 6.0),
    ([[0, 0], [0, 2], [3, 2], [3, 0]], 6.0),  # clockwise: the same area
    ([[0, 0], [4, 0], [0, 3]], 6.0),
    ([[1, 1], [2, 1], [2, 2], [1, 2]], 1.0),
])
def test_polygon_area_is_the_shoelace_area(poly, area):
    assert polygon_area(np.array(poly, float)) == area
