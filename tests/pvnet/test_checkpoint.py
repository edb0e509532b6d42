"""Checkpoints and model files (pvnet_data.pvnet.checkpoint): a model file
holding anything but tensors and plain data is refused without being
unpickled, and without advice to unpickle it."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch", reason="model files are torch files (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data.errors import PvnetDataError  # noqa: E402
from pvnet_data.pvnet.checkpoint import load_model  # noqa: E402
from pvnet_data.pvnet.model import PVNet  # noqa: E402


class _Payload:
    """Stands for any object a tampered file could make torch.load build."""

    def __reduce__(self):
        return (print, ("this ran while loading",))


def test_a_tampered_model_file_is_refused(tmp_path):
    model = PVNet(1, 3)
    classes = {"obj_ids": [1], "keypoints_3d": [[[0.0, 0.0, 0.0]] * 3], "diameters": [0.1], "names": ["a"]}
    torch.save({"model": model.state_dict(), "classes": classes, "epoch": 0, "extra": _Payload()},
               tmp_path / "model.pt")
    with pytest.raises(PvnetDataError, match="model.pt: not a pvnet-data model file") as err:
        load_model(tmp_path)
    assert "weights_only" not in str(err.value)  # never the advice to unpickle it
    torch.save({"model": model.state_dict(), "classes": classes, "epoch": 0, "input_size": [64, 64]},
               tmp_path / "model.pt")
    _, table = load_model(tmp_path)  # the same file without the object loads
    assert table.obj_ids == (1,)
