"""Background photos: recursive folders, aspect-kept random crops, determinism, bad files."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pvnet_data.assets.backgrounds import Backgrounds
from pvnet_data.errors import DatasetError, SpecError


def make_photos(root):
    (root / "a" / "b").mkdir(parents=True)
    # A horizontal ramp: the crop's colours tell where it came from.
    ramp = np.repeat(np.linspace(0, 255, 400)[None, :], 100, 0).astype(np.uint8)
    cv2.imwrite(str(root / "a" / "ramp.png"), np.dstack([ramp] * 3))
    cv2.imwrite(str(root / "a" / "b" / "red.jpg"), np.full((300, 500, 3), (0, 0, 255), np.uint8))
    (root / "notes.txt").write_text("not a photo")


def test_folder_is_searched_recursively_and_crops_keep_aspect(tmp_path):
    make_photos(tmp_path)
    bg = Backgrounds(tmp_path)
    assert [p.name for p in bg.files] == ["red.jpg", "ramp.png"]
    names = set()
    for seed in range(20):
        img, name = bg.sample(np.random.default_rng(seed), 160, 120)
        assert img.shape == (120, 160, 3) and img.dtype == np.uint8
        names.add(name)
        if name.endswith("red.jpg"):
            assert np.abs(img.astype(int) - [255, 0, 0]).max() <= 3  # RGB order
        else:
            # The 400x100 ramp is scaled by >= 1.2 (to cover 120 rows) in both axes
            # alike, so the crop's columns rise at <= 255 / (400 * 1.2) per pixel.
            row = img[60, :, 0].astype(float)
            slope = np.polyfit(np.arange(160), row, 1)[0]
            assert 0 < slope <= 255 / (400 * 1.2) + 0.02
    assert names == {"a/b/red.jpg", "a/ramp.png"}
    a = bg.sample(np.random.default_rng(3), 160, 120)[0]
    b = bg.sample(np.random.default_rng(3), 160, 120)[0]
    np.testing.assert_array_equal(a, b)


def test_empty_folder_and_broken_photo(tmp_path, caplog):
    spec_file = tmp_path / "mine.yaml"
    with pytest.raises(SpecError, match=r"mine\.yaml: backgrounds\.dir: expected jpg or png photos"):
        Backgrounds(tmp_path, spec_file)
    (tmp_path / "broken.jpg").write_bytes(b"not a jpeg")
    # The folder's only photo cannot be read: refused, not replaced by procedural backgrounds in silence.
    with pytest.raises(SpecError, match=r"mine\.yaml: backgrounds\.dir: none of the 1 photo file\(s\).*broken\.jpg"):
        Backgrounds(tmp_path, spec_file)
    # Beside a good photo it is left out, said once.
    cv2.imwrite(str(tmp_path / "good.png"), np.full((40, 50, 3), 90, np.uint8))
    bg = Backgrounds(tmp_path, spec_file)
    assert [p.name for p in bg.files] == ["good.png"] and [p.name for p, _ in bg.unreadable] == ["broken.jpg"]
    bg.warn_unreadable()
    assert caplog.text.count("1 of 2 image files are left out, drawing from the other 1: broken.jpg: not JPEG or "
                             "PNG data") == 1
    assert {bg.sample(np.random.default_rng(s), 64, 48)[1] for s in range(5)} == {"good.png"}


def test_a_photo_cut_short_is_left_out_at_load(tmp_path, caplog):
    """A JPEG or PNG whose copy stopped half-way keeps a valid header: it is
    found by its missing last marker when the folder is read, in every process
    alike, and never drawn (not replaced by a procedural background)."""
    rng = np.random.default_rng(0)
    photo = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "good.jpg"), photo)
    whole_jpg = cv2.imencode(".jpg", photo)[1].tobytes()
    whole_png = cv2.imencode(".png", photo)[1].tobytes()
    (tmp_path / "half.jpg").write_bytes(whole_jpg[: len(whole_jpg) // 2])
    (tmp_path / "half.png").write_bytes(whole_png[: len(whole_png) // 2])
    bg = Backgrounds(tmp_path)
    assert [p.name for p in bg.files] == ["good.jpg"]
    assert dict((p.name, why) for p, why in bg.unreadable) == {
        "half.jpg": "a JPEG cut short (no end-of-image marker)", "half.png": "a PNG cut short (no IEND chunk)"}
    bg.warn_unreadable()
    assert "2 of 3 image files are left out" in caplog.text
    assert {bg.sample(np.random.default_rng(s), 64, 48)[1] for s in range(10)} == {"good.jpg"}
    # A JPEG with bytes after its end marker (some cameras write them) is whole.
    (tmp_path / "padded.jpg").write_bytes(whole_jpg + b"\0" * 100)
    assert "padded.jpg" in [p.name for p in Backgrounds(tmp_path).files]


def test_a_photo_that_does_not_decode_is_drawn_past_the_same_in_every_process(tmp_path, caplog):
    """A file that looks whole but does not decode is left out when drawn, and
    another photo drawn from the same generator: a process that met it before
    and one that meets it now give the same background."""
    rng = np.random.default_rng(0)
    for name in ("a.png", "c.png"):
        cv2.imwrite(str(tmp_path / name), rng.integers(0, 256, (60, 80, 3), dtype=np.uint8))
    (tmp_path / "b.jpg").write_bytes(b"\xff\xd8\xff\xe0" + b"\0" * 20 + b"\xff\xd9")  # whole, yet no picture
    seeds = range(30)
    fresh = [Backgrounds(tmp_path).sample(np.random.default_rng(s), 32, 24) for s in seeds]
    caplog.clear()
    warm = Backgrounds(tmp_path)
    warmed = [warm.sample(np.random.default_rng(s), 32, 24) for s in seeds]
    assert {name for _, name in fresh} == {"a.png", "c.png"}
    for (ia, na), (ib, nb) in zip(fresh, warmed):
        assert na == nb and np.array_equal(ia, ib)
    # One process warns once, however often the file is drawn.
    assert caplog.text.count("it is left out and another image drawn") == 1
    # When no photo decodes, the draw stops with an error naming the folder.
    only = tmp_path / "only"
    only.mkdir()
    (only / "b.jpg").write_bytes((tmp_path / "b.jpg").read_bytes())
    with pytest.raises(DatasetError, match="none of its 1 image files decodes"):
        Backgrounds(only).sample(np.random.default_rng(0), 32, 24)


def test_procedural_backgrounds_vary():
    bg = Backgrounds(None)
    imgs = [bg.sample(np.random.default_rng(s), 64, 48)[0] for s in range(5)]
    assert all(i.std() > 10 for i in imgs)
    assert len({i.tobytes() for i in imgs}) == 5


@pytest.mark.gl
def test_renders_use_the_folder(write_spec, tmp_path):
    from pvnet_data import open_dataset
    from pvnet_data import render_dataset
    from pvnet_data.spec import load_spec
    from pvnet_data.renderers import RendererFactory

    photos = tmp_path / "photos"
    make_photos(photos)
    spec = load_spec(write_spec(**{"backgrounds.dir": str(photos), "renders.count": 4}))
    ds = open_dataset(render_dataset(spec, RendererFactory("osmesa", 1), workers=1, progress=False))
    assert {s["params"]["background"] for s in ds} <= {"a/b/red.jpg", "a/ramp.png"}
    red = [s for s in ds if s["params"]["background"] == "a/b/red.jpg"]
    for s in red:
        off = s["rgb"][s["mask"] == 0].astype(int)
        assert np.abs(off - [255, 0, 0]).max() <= 3


def test_photos_are_decoded_once_and_give_the_same_backgrounds(tmp_path, monkeypatch):
    from pvnet_data.assets import backgrounds

    rng = np.random.default_rng(1)
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"p{i}.jpg"), rng.integers(0, 256, (90, 120, 3), dtype=np.uint8))
    decoded = []
    real = backgrounds.read_image_file
    monkeypatch.setattr(backgrounds, "read_image_file", lambda p, f: decoded.append(p) or real(p, f))
    cached = Backgrounds(tmp_path)
    a = [cached.sample(np.random.default_rng(s), 64, 48) for s in range(12)]
    assert len(decoded) == 3  # each photo once
    monkeypatch.setattr(backgrounds, "CACHE_BYTES", 0)  # keeps only the last photo: decoded again and again
    uncached = Backgrounds(tmp_path)
    b = [uncached.sample(np.random.default_rng(s), 64, 48) for s in range(12)]
    assert len(decoded) > 3 + 3
    for (ia, na), (ib, nb) in zip(a, b):
        assert na == nb and np.array_equal(ia, ib)
