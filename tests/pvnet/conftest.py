"""What the PVNet tests share: a tiny rendered data set to train on."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def tiny_data(make_dataset):
    """12 renders of the demo object, near the camera: the data the trainer's
    tests train a few steps on (read only)."""
    return make_dataset("train", renders={"count": 12, "viewpoints": {"distance_m": [0.25, 0.35]}})
