"""Image files made elsewhere (imports, background photos, predict's images): a
damaged one is an error naming it, never wrong pixels with libjpeg's unnamed
"Corrupt JPEG data" line on the terminal (pvnet_data.store.images)."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from pvnet_data.errors import DatasetError
from pvnet_data.store.images import decode_image_file, read_image_file


def _jpeg(tmp_path, damage: str):
    rng = np.random.default_rng(0)
    ok, data = cv2.imencode(".jpg", rng.integers(0, 256, (120, 160, 3), dtype=np.uint8))
    data = bytearray(data.tobytes())
    half = len(data) // 2
    if damage == "flipped":
        for i in range(half, half + 300):
            data[i] ^= 0xFF
    elif damage == "cut":
        data = data[:half]
    path = tmp_path / f"{damage}.jpg"
    path.write_bytes(bytes(data))
    return path


def test_a_whole_file_decodes_to_the_same_pixels(tmp_path):
    path = _jpeg(tmp_path, "none")
    np.testing.assert_array_equal(read_image_file(path, cv2.IMREAD_COLOR), cv2.imread(str(path), cv2.IMREAD_COLOR))


@pytest.mark.parametrize("damage, says", [("flipped", "this image is damaged: the decoder says 'Corrupt JPEG data"),
                                          ("cut", "cannot read this image: not png or jpg data, or damaged")])
def test_damaged_jpeg_data_is_named(tmp_path, capfd, damage, says):
    path = _jpeg(tmp_path, damage)
    with pytest.raises(DatasetError) as err:
        read_image_file(path, cv2.IMREAD_COLOR)
    assert str(err.value).startswith(f"{path}: {says}"), str(err.value)
    assert capfd.readouterr().err == ""  # nothing reached the terminal unnamed


def test_no_image_at_all(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        read_image_file(tmp_path / "missing.png", cv2.IMREAD_COLOR)
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(DatasetError, match="the file is empty"):
        read_image_file(tmp_path / "empty.png", cv2.IMREAD_COLOR)
    with pytest.raises(DatasetError, match="not png or jpg data"):
        decode_image_file(np.frombuffer(b"not an image", np.uint8), cv2.IMREAD_COLOR, "notes.png")


def test_predict_names_a_damaged_image(tmp_path):
    path = _jpeg(tmp_path, "flipped")
    command = str(__import__("pathlib").Path(sys.executable).parent / "pvnet-data")
    run = subprocess.run([command, "predict", "--model", str(tmp_path / "none"), str(path), "--K", "100,100,80,60",
                          "--out", str(tmp_path / "out")], capture_output=True, text=True)
    if "needs torch" in run.stderr:
        pytest.skip("predict needs torch (the train extra)")
    assert run.returncode == 2, run.stderr
    assert run.stderr.splitlines() == [f"pvnet-data predict: error: {path}: this image is damaged: the decoder says "
                                       "'Corrupt JPEG data: premature end of data segment'; its pixels would be "
                                       "wrong (fetch or export the file again)"]
    assert not (tmp_path / "out").exists()
