"""The PVNet network (pvnet_data.pvnet.model): its outputs' shapes, and
ImageNet backbone weights loaded by name, a shape mismatch named."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch", reason="the model needs torch (the train extra)")
pytestmark = pytest.mark.torch  # deselected by the newest-releases run (.ci/run)

from pvnet_data.errors import PvnetDataError  # noqa: E402
from pvnet_data.pvnet.model import PVNet, load_backbone_weights, normalize  # noqa: E402


def test_model_shapes_and_backbone_weights(tmp_path):
    model = PVNet(num_classes=2, num_keypoints=9)
    seg, vertex = model(torch.zeros(1, 3, 64, 96))
    assert seg.shape == (1, 3, 64, 96) and vertex.shape == (1, 2, 9, 2, 64, 96)
    other = PVNet(2, 9)
    state = {k: v.clone() + 1 for k, v in other.backbone.state_dict().items()}
    state["fc.weight"] = torch.zeros(1000, 512)
    torch.save(state, tmp_path / "resnet18.pth")
    loaded = load_backbone_weights(model, tmp_path / "resnet18.pth")
    assert "layer4.1.conv2.weight" in loaded and "fc.weight" not in loaded
    torch.testing.assert_close(model.backbone.conv1.weight, state["conv1.weight"])
    state["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(state, tmp_path / "bad.pth")
    with pytest.raises(PvnetDataError, match="shape mismatch at conv1.weight"):
        load_backbone_weights(model, tmp_path / "bad.pth")


def test_normalize_is_imagenets_mean_and_std_in_channels_first():
    image = torch.zeros(1, 2, 3, 3, dtype=torch.uint8)  # (B, H, W, RGB)
    image[..., 0], image[..., 2] = 255, 128  # red full, green none, blue half
    out = normalize(image)
    assert out.shape == (1, 3, 2, 3)
    # (value / 255 - ImageNet's mean) / its std, per channel: R (1 - 0.485) / 0.229, G -0.456 / 0.224,
    # B (128 / 255 - 0.406) / 0.225.
    for channel, want in enumerate((2.2489083, -2.0357143, 0.4264924)):
        torch.testing.assert_close(out[0, channel], torch.full((2, 3), want), atol=1e-6, rtol=0)
