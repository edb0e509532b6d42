"""The ``train:`` section of a spec: the bundled PVNet's training settings and
its augmentation."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from pydantic import Field, field_validator

from pvnet_data.spec.types import _Frozen, _range

__all__ = ["AugmentSpec", "TrainSpec"]


class AugmentSpec(_Frozen):
    crop_scale: _range(0.05, 20) = (0.8, 1.2)
    rotate_deg: _range(-180, 180) = (-30.0, 30.0)
    rotate_p: float = Field(0.5, ge=0.0, le=1.0)
    color_jitter: tuple[float, float, float, float] = (0.1, 0.1, 0.05, 0.05)
    color_p: float = Field(0.5, ge=0.0, le=1.0)
    blur_sigma: _range(0, 20) = (0.5, 1.5)
    blur_p: float = Field(0.3, ge=0.0, le=1.0)


class TrainSpec(_Frozen):
    data: tuple[str, ...] = ("renders", "composites")
    val: tuple[str, ...] = ()
    val_fraction: float = Field(0.0, ge=0.0, lt=1.0)
    epochs: int = Field(200, ge=1, le=100000)
    batch_size: int = Field(32, ge=1, le=4096)
    lr: float = Field(1e-3, gt=0.0)
    lr_step_epochs: int = Field(20, ge=1)
    lr_gamma: float = Field(0.5, gt=0.0, le=1.0)
    weight_decay: float = Field(0.0, ge=0.0)
    input_size: tuple[int, int] = (256, 256)
    steps_per_epoch: Optional[int] = Field(None, ge=1)
    val_every: int = Field(1, ge=1)
    val_samples: int = Field(200, ge=1)
    val_pose_samples: int = Field(20, ge=0)
    log_every: int = Field(20, ge=1)
    workers: int = Field(2, ge=0, le=64)
    seed: int = Field(0, ge=0)
    backbone_weights: Optional[Path] = None
    amp: bool = True
    augment: AugmentSpec = AugmentSpec()

    @field_validator("input_size")
    @classmethod
    def _size(cls, hw):
        if min(hw) < 32 or any(v % 8 for v in hw):
            raise ValueError(f"expected [height, width], each a multiple of 8 and at least 32, got {list(hw)}")
        return hw
