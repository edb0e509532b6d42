"""Torch files read safely (pvnet_data.pvnet.torchfile): weights and plain data
load; a file holding any other pickled object is refused without running it
(its payload would leave a marker file); every other failure names the file."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

torch = pytest.importorskip("torch", reason="torch files need torch (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data.errors import PvnetDataError  # noqa: E402
from pvnet_data.pvnet.torchfile import first_line, load_weights_only  # noqa: E402


class _Payload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_weights_and_plain_data_load_as_saved(tmp_path):
    saved = {"model": {"w": torch.arange(6.0).reshape(2, 3)}, "epoch": 3, "names": ["a"], "size": (64, 64)}
    torch.save(saved, tmp_path / "m.pt")
    got = load_weights_only(tmp_path / "m.pt")
    assert got["epoch"] == 3 and got["names"] == ["a"] and tuple(got["size"]) == (64, 64)
    torch.testing.assert_close(got["model"]["w"], saved["model"]["w"])


def test_a_pickled_object_is_refused_and_never_run(tmp_path):
    marker = tmp_path / "ran"
    torch.save({"model": {}, "extra": _Payload(marker)}, tmp_path / "m.pt")
    with pytest.raises(PvnetDataError) as e:
        load_weights_only(tmp_path / "m.pt")
    assert not marker.exists()
    msg = str(e.value)
    assert msg.startswith(f"{tmp_path / 'm.pt'}: not a pvnet-data model file (it holds a pickled ")
    assert "weights_only" not in msg and "loading it could run code it holds" in msg


@pytest.mark.parametrize("make, words", [
    (lambda p: None, "no such file"),
    (lambda p: p.mkdir(), "expected a file, found a folder"),
    (lambda p: p.write_bytes(b"just some text"), "not a checkpoint (not a file that torch.save writes)"),
    (lambda p: torch.save([1, 2], p), "not a checkpoint (expected a dict of weights and settings, found a list)"),
])
def test_what_is_not_a_torch_dict_is_named(tmp_path, make, words):
    path = tmp_path / "c.pt"
    make(path)
    with pytest.raises(PvnetDataError) as e:
        load_weights_only(path, what="checkpoint", option="--resume")
    assert str(e.value) == f"{path}: --resume: {words}"


def test_a_damaged_torch_file_is_named_in_one_line(tmp_path):
    torch.save({"w": torch.zeros(100)}, tmp_path / "m.pt")
    assert zipfile.is_zipfile(tmp_path / "m.pt")  # torch.save's format: a zip archive
    data = (tmp_path / "m.pt").read_bytes()
    (tmp_path / "m.pt").write_bytes(data[:len(data) // 2])  # cut short: a copy that stopped
    with pytest.raises(PvnetDataError) as e:
        load_weights_only(tmp_path / "m.pt")
    assert "not a pvnet-data model file (a damaged or foreign torch file: " in str(e.value)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("text, short", [
    ("[enforce fail at inline_container.cc:180] . file not found: data.pkl", "file not found: data.pkl"),
    ("PytorchStreamReader failed. Another sentence here.", "PytorchStreamReader failed"),
    ("line one\nline two", "line one"),
    ("", "RuntimeError"),
])
def test_first_line_is_the_first_sentence_without_a_cpp_location(text, short):
    assert first_line(RuntimeError(text)) == short
