"""PVNet's network (Peng et al., CVPR 2019, Fig. 2): a ResNet-18 backbone kept at
output stride 8 (layer3 and layer4 dilated instead of strided), its fully
connected layer replaced by a 3x3 convolution, and a decoder that repeatedly
concatenates a skip connection, convolves and upsamples back to full
resolution, ending in a 1x1 convolution to per-pixel class scores (C + 1) and
unit vectors to each keypoint ((K + 1) x 2 per object class).

The backbone follows torchvision's ResNet-18 layout and parameter names, so
weights saved from torchvision (``resnet18.pth``) load into it from a local
file; nothing is downloaded.
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from pvnet_data.errors import PvnetDataError
from pvnet_data.pvnet.torchfile import load_weights_only

__all__ = ["BasicBlock", "ResNet18OS8", "PVNet", "normalize", "load_backbone_weights"]


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes, planes, stride=1, dilation=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18OS8(nn.Module):
    """ResNet-18 at output stride 8: returns the features at 1/2, 1/4, 1/8 and the
    dilated last stage."""

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.inplanes = 64
        self.layer1 = self._layer(64, 1, 1)
        self.layer2 = self._layer(128, 2, 1)
        self.layer3 = self._layer(256, 1, 2)  # stride replaced by dilation
        self.layer4 = self._layer(512, 1, 4)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def _layer(self, planes, stride, dilation):
        downsample = None
        if stride != 1 or self.inplanes != planes:
            downsample = nn.Sequential(nn.Conv2d(self.inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes))
        first_dilation = 1 if dilation == 1 else dilation // 2
        layers = [BasicBlock(self.inplanes, planes, stride, first_dilation, downsample)]
        self.inplanes = planes
        layers.append(BasicBlock(planes, planes, 1, dilation))
        return nn.Sequential(*layers)

    def forward(self, x):
        x2 = self.relu(self.bn1(self.conv1(x)))  # 1/2, 64
        x4 = self.layer1(self.maxpool(x2))  # 1/4, 64
        x8 = self.layer2(x4)  # 1/8, 128
        x16 = self.layer3(x8)  # 1/8 (dilated), 256
        x32 = self.layer4(x16)  # 1/8 (dilated), 512
        return x2, x4, x8, x32


def _stage(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.LeakyReLU(0.1, True))


class PVNet(nn.Module):
    """Segmentation (C + 1 classes, 0 = background) and vector fields
    ((K + 1) keypoints x 2 components x C classes) at full resolution."""

    def __init__(self, num_classes: int, num_keypoints: int):
        super().__init__()
        self.num_classes, self.num_keypoints = num_classes, num_keypoints
        self.backbone = ResNet18OS8()
        self.fc = _stage(512, 256)  # the fully connected layer, as a convolution
        self.up8 = _stage(256 + 128, 128)
        self.up4 = _stage(128 + 64, 64)
        self.up2 = _stage(64 + 64, 32)
        self.head = nn.Sequential(_stage(32 + 3, 32), nn.Conv2d(32, (num_classes + 1) + 2 * num_keypoints * num_classes, 1))

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``image`` (B, 3, H, W) normalized; returns ``(seg (B, C+1, H, W), vertex
        (B, C, K, 2, H, W))``, the vectors not yet normalized."""
        B, _, H, W = image.shape
        x2, x4, x8, x32 = self.backbone(image)
        f = self.fc(x32)
        f = self.up8(torch.cat([f, x8], 1))
        f = F.interpolate(f, size=x4.shape[-2:], mode="bilinear", align_corners=False)
        f = self.up4(torch.cat([f, x4], 1))
        f = F.interpolate(f, size=x2.shape[-2:], mode="bilinear", align_corners=False)
        f = self.up2(torch.cat([f, x2], 1))
        f = F.interpolate(f, size=(H, W), mode="bilinear", align_corners=False)
        out = self.head(torch.cat([f, image], 1))
        C = self.num_classes
        seg = out[:, :C + 1]
        vertex = out[:, C + 1:].reshape(B, C, self.num_keypoints, 2, H, W)
        return seg, vertex


#: ImageNet normalization, as torchvision's weights expect.
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def normalize(images_uint8: torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float, ImageNet-normalized."""
    x = images_uint8.permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(STD, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std


def load_backbone_weights(model: PVNet, path: str | Path) -> list[str]:
    """Load torchvision-format ResNet-18 weights from a local file into the
    backbone (``fc.*`` is skipped); returns the keys loaded."""
    path = Path(path)
    state = load_weights_only(path, "cpu", what="torch state dict of ResNet-18 weights", option="--backbone-weights")
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    own = model.backbone.state_dict()
    picked = {k: v for k, v in state.items() if k in own and not k.startswith("fc.")}
    bad = [k for k, v in picked.items() if tuple(v.shape) != tuple(own[k].shape)]
    if bad or not picked:
        raise PvnetDataError(f"{path}: --backbone-weights: expected torchvision ResNet-18 weights; "
                             f"{'shape mismatch at ' + bad[0] if bad else 'no matching keys'}")
    model.backbone.load_state_dict(picked, strict=False)
    return sorted(picked)
