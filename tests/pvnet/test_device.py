"""``--device`` (pvnet_data.pvnet.device): a torch device that exists here, or
one line saying why not; CUDA's presence is faked with monkeypatch, so the
checks run on any machine."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch", reason="devices are torch's (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data.errors import PvnetDataError  # noqa: E402
from pvnet_data.pvnet.device import default_device, resolve_device  # noqa: E402


@pytest.fixture
def gpus(monkeypatch):
    def fake(count: int):
        monkeypatch.setattr(torch.cuda, "is_available", lambda: count > 0)
        monkeypatch.setattr(torch.cuda, "device_count", lambda: count)
    return fake


@pytest.mark.parametrize("name", ["cpu", "CPU", " cpu ", torch.device("cpu")])
def test_the_cpu_in_any_spelling(name):
    assert resolve_device(name) == torch.device("cpu")


def test_no_name_is_the_default(gpus):
    gpus(0)
    assert default_device() == "cpu" and resolve_device(None) == torch.device("cpu")
    assert resolve_device("", default="cpu") == torch.device("cpu")
    gpus(2)
    assert default_device() == "cuda" and resolve_device(None) == torch.device("cuda")


def test_gpus_that_are_there_and_those_that_are_not(gpus):
    gpus(2)
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    with pytest.raises(PvnetDataError, match=r"^--device cuda:2: only 2 CUDA devices visible \(cuda:0 to cuda:1\)$"):
        resolve_device("cuda:2")
    gpus(1)
    with pytest.raises(PvnetDataError, match=r"^--device cuda:1: only 1 CUDA device visible \(cuda:0\)$"):
        resolve_device("cuda:1")
    gpus(0)
    with pytest.raises(PvnetDataError, match=r"^--device cuda: no CUDA device \(.*\); use --device cpu$"):
        resolve_device("cuda")


@pytest.mark.parametrize("name", ["gpu", "cuda:x", "tpu0"])
def test_a_name_torch_does_not_know_is_named(name):
    with pytest.raises(PvnetDataError) as e:
        resolve_device(name)
    assert str(e.value) == f"--device {name}: expected cpu, cuda or cuda:N (N: a GPU's index), got {name!r}"
