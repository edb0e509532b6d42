"""Preview pictures (pvnet_data.reports.preview), on made-up samples: the
zoom window holds every visible box, keeps the image's aspect ratio and stays
inside it; drawing tints only the instance's pixels (and what its outline,
box and keypoints touch); a contact sheet places each tile; a preview is told
from any other PNG by its text chunk."""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data.reports.preview import PALETTE, PREVIEW_SOFTWARE, contact_sheet, draw_sample, is_preview, zoom_window


def _sample(boxes, shape=(120, 160)):
    """A grey image with an instance per BOP box [x, y, w, h] (w = x_max - x_min)."""
    H, W = shape
    mask = np.zeros(shape, np.uint16)
    instances = []
    for i, (x, y, w, h) in enumerate(boxes):
        mask[y:y + h + 1, x:x + w + 1] = i + 1
        instances.append({"obj_id": 1, "bbox_visib": [x, y, w, h], "R": np.eye(3), "t": np.array([0, 0, 1.0]),
                          "K": np.eye(3), "keypoints_2d": np.array([[x + 1.0, y + 1.0], [x + 2.0, y + 2.0]]),
                          "visib_fract": 1.0})
    return {"rgb": np.full((H, W, 3), 100, np.uint8), "mask": mask, "instances": instances}


@pytest.mark.parametrize("boxes", [[[50, 40, 10, 8]], [[10, 10, 5, 5], [120, 90, 20, 20]], [[0, 0, 3, 3]],
                                   [[150, 110, 9, 9]]])
def test_the_zoom_window_holds_every_box_inside_the_image_at_its_aspect(boxes):
    s = _sample(boxes)
    x0, y0, x1, y1 = zoom_window(s, margin=0.4, minimum=32)
    assert 0 <= x0 < x1 <= 160 and 0 <= y0 < y1 <= 120
    assert (x1 - x0) / (y1 - y0) == pytest.approx(160 / 120, abs=0.03)
    for x, y, w, h in boxes:
        assert x0 <= x and x + w + 1 <= x1 and y0 <= y and y + h + 1 <= y1  # every visible pixel in view
    assert x1 - x0 >= 32


def test_a_sample_without_visible_instances_is_shown_whole():
    s = _sample([])
    assert zoom_window(s) == (0, 0, 160, 120)


def test_drawing_changes_the_instance_and_what_its_marks_touch_only():
    s = _sample([[60, 40, 30, 20]])
    img = draw_sample(s, objects={})  # an object without its info: no box
    changed = np.any(img != s["rgb"], axis=-1)
    assert changed[45:55, 70:85].all()  # tinted inside
    tint = 0.7 * 100 + 0.3 * np.array(PALETTE[0])
    np.testing.assert_allclose(img[50, 80], tint.astype(np.uint8), atol=1)
    grown = np.zeros_like(changed)
    grown[36:64, 56:94] = True  # the box, its outline and the keypoints' rings (radius 3, antialiased) around it
    assert not changed[~grown].any()
    np.testing.assert_array_equal(s["rgb"], 100)  # the sample's own image untouched


def test_a_contact_sheet_places_each_tile_under_its_label():
    tiles = [np.full((60, 80, 3), v, np.uint8) for v in (50, 150, 250)]
    sheet = contact_sheet(tiles, ["a", "b", "c"], columns=2, tile_width=40)
    assert sheet.shape == (2 * (30 + 4) + 4, 2 * (40 + 4) + 4, 3)
    assert (sheet[4 + 25, 4 + 30] == 50).all() and (sheet[4 + 25, 48 + 30] == 150).all()  # below the labels
    assert (sheet[38 + 25, 4 + 30] == 250).all() and (sheet[38 + 25, 48 + 30] == 32).all()  # the empty cell


def test_a_preview_is_told_by_its_text_chunk(tmp_path):
    from PIL import Image, PngImagePlugin

    info = PngImagePlugin.PngInfo()
    info.add_text("Software", PREVIEW_SOFTWARE)
    Image.new("RGB", (4, 4)).save(tmp_path / "ours.png", pnginfo=info)
    Image.new("RGB", (4, 4)).save(tmp_path / "other.png")
    (tmp_path / "text.png").write_text("not an image")
    assert is_preview(tmp_path / "ours.png")
    assert not is_preview(tmp_path / "other.png") and not is_preview(tmp_path / "text.png")
    assert not is_preview(tmp_path / "missing.png")
