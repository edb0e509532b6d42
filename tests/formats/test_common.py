"""What the formats share (pvnet_data.formats.common), pure (no OpenGL): the
importers' unit guard, the checked, threaded image writer, and which colour
files a shard may store as they are (read back with OpenCV and PIL here)."""

from __future__ import annotations

import zlib

import cv2
import numpy as np
import pytest

from pvnet_data import DatasetError
from pvnet_data.formats.common import ImageWriter, check_units, plain_rgb_format, read_color_image, write_image
from pvnet_data.store.shards import decode_image


def test_unit_guard_names_the_likely_unit():
    assert "likely in millimetres" in check_units("m.ply", 106.0, "m")
    assert "likely in metres" in check_units("m.ply", 0.000106, "mm")
    assert check_units("m.ply", 0.106, "m") is None


def test_image_writer_writes_everything_and_names_the_file_it_cannot_write(tmp_path):
    images = [np.full((20, 30), k, np.uint8) for k in range(40)]
    with ImageWriter(threads=3, pending=4) as writer:
        for k, image in enumerate(images):
            writer.write(tmp_path / f"{k}.png", image)
    for k, image in enumerate(images):
        assert np.array_equal(cv2.imread(str(tmp_path / f"{k}.png"), cv2.IMREAD_UNCHANGED), image)
    missing = tmp_path / "no such folder" / "a.png"
    with pytest.raises(DatasetError, match="no such folder/a.png.*cannot be written"):
        write_image(missing, images[0])
    with pytest.raises(DatasetError, match="a.png"):  # raised by a later write, or on leaving the block
        with ImageWriter(threads=2) as writer:
            writer.write(missing, images[0])
            writer.write(tmp_path / "b.png", images[1])
    with pytest.raises(DatasetError, match="a.png"):  # by close, when no later write saw it
        writer = ImageWriter(threads=1)
        writer.write(missing, images[0])
        writer.close()
    with pytest.raises(DatasetError, match="cannot be written"):
        write_image(tmp_path / "c.unknown-extension", images[0])


def test_only_plain_rgb_files_are_stored_as_they_are(tmp_path):
    import io

    from PIL import Image

    rng = np.random.default_rng(5)
    bgr = rng.integers(0, 256, (24, 40, 3), dtype=np.uint8)
    files = {"rgb.png": cv2.imencode(".png", bgr)[1], "rgb.jpg": cv2.imencode(".jpg", bgr)[1],
             "grey.png": cv2.imencode(".png", bgr[..., 0])[1], "grey.jpg": cv2.imencode(".jpg", bgr[..., 0])[1],
             "rgba.png": cv2.imencode(".png", np.dstack([bgr, bgr[..., :1]]))[1],
             "deep.png": cv2.imencode(".png", bgr.astype(np.uint16) * 257)[1]}
    exif = Image.Exif()
    exif[0x0112] = 6  # orientation: rotate 90 degrees on display
    buf = io.BytesIO()
    Image.fromarray(bgr[..., ::-1]).save(buf, "JPEG", exif=exif.tobytes(), quality=95)
    files["exif.jpg"] = np.frombuffer(buf.getvalue(), np.uint8)
    expected = {"rgb.png": "png", "rgb.jpg": "jpg"}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data.tobytes())
        assert plain_rgb_format(data.tobytes()) == expected.get(name), name
        rgb, given = read_color_image(tmp_path / name)
        assert rgb.shape == (24, 40, 3), name  # the file's own grid: EXIF's rotation ignored
        if given is not None:  # what a shard stores is what its reader gives back, pixel for pixel
            assert given[1] == expected[name] and np.array_equal(decode_image(given[0], color=True), rgb)
    # EXIF where decoders still find it: a JPEG's APP1 between its frame header
    # and its scan, a PNG's eXIf chunk after the image data.
    tiff = exif.tobytes()
    tiff = tiff[6:] if tiff.startswith(b"Exif\x00\x00") else tiff
    jpg = files["rgb.jpg"].tobytes()
    sos = jpg.index(b"\xff\xda")
    app1 = b"\xff\xe1" + (len(tiff) + 8).to_bytes(2, "big") + b"Exif\x00\x00" + tiff
    png = files["rgb.png"].tobytes()
    iend = png.rindex(b"IEND") - 4
    chunk = len(tiff).to_bytes(4, "big") + b"eXIf" + tiff + zlib.crc32(b"eXIf" + tiff).to_bytes(4, "big")
    late = {"late-exif.jpg": jpg[:sos] + app1 + jpg[sos:], "late-exif.png": png[:iend] + chunk + png[iend:]}
    for name, data in late.items():
        assert cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR).shape == (40, 24, 3)  # found: rotates
        assert plain_rgb_format(data) is None, name
        (tmp_path / name).write_bytes(data)
        rgb, given = read_color_image(tmp_path / name)
        assert rgb.shape == (24, 40, 3) and given is None
        # The shards' reader ignores the orientation too, whatever bytes it is given.
        assert decode_image(np.frombuffer(data, np.uint8), color=True).shape == (24, 40, 3)
    assert plain_rgb_format(files["rgb.jpg"].tobytes()[:30]) is None  # cut short: no frame header
    assert plain_rgb_format(b"GIF89a") is None
    with pytest.raises(DatasetError, match="missing.png.*cannot read"):
        read_color_image(tmp_path / "missing.png")
