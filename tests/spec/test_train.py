"""The ``train:`` section (pvnet_data.spec.train): the bundled PVNet's
settings and augmentation, each bad one named."""

from __future__ import annotations

import pytest

from pvnet_data.spec import TrainSpec, load_spec


@pytest.mark.parametrize("override, field, words", [
    ("train.input_size=[30, 64]", "train.input_size", "each a multiple of 8 and at least 32, got [30, 64]"),
    ("train.input_size=[36, 64]", "train.input_size", "each a multiple of 8 and at least 32, got [36, 64]"),
    ("train.epochs=0", "train.epochs", "greater than or equal to 1"),
    ("train.lr=0", "train.lr", "greater than 0"),
    ("train.val_fraction=1", "train.val_fraction", "less than 1"),
    ("train.augment.rotate_deg=[-200, 30]", "train.augment.rotate_deg", ">= -180"),
    ("train.augment.rotate_p=1.5", "train.augment.rotate_p", "less than or equal to 1"),
])
def test_bad_fields_are_named(named_both_ways, override, field, words):
    named_both_ways(override, field, words)


@pytest.mark.parametrize("size", [(32, 32), (256, 320), (480, 640)])
def test_multiples_of_8_from_32_are_input_sizes(write_spec, size):
    assert load_spec(write_spec(), [f"train.input_size=[{size[0]}, {size[1]}]"]).train.input_size == size


def test_a_spec_without_train_trains_on_renders_and_composites():
    assert TrainSpec().data == ("renders", "composites") and TrainSpec().augment.crop_scale == (0.8, 1.2)
