"""What the PVNet tests share: a tiny rendered data set to train on, and one
to predict and evaluate poses on."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def tiny_data(make_dataset):
    """12 renders of the demo object, near the camera: the data the trainer's
    tests train a few steps on (read only)."""
    return make_dataset("train", renders={"count": 12, "viewpoints": {"distance_m": [0.25, 0.35]}})


@pytest.fixture(scope="session")
def pose_data(tmp_path_factory):
    """Renders and two-instance composites at 320x240, rendered once: what the
    predict and evaluate tests pose; returns (data set folder, a folder for outputs)."""
    import yaml

    from pvnet_data import render_dataset
    from pvnet_data.spec import load_spec
    from pvnet_data.renderers import RendererFactory

    from conftest import tiny_spec_dict

    tmp = tmp_path_factory.mktemp("eval")
    d = tiny_spec_dict(tmp / "data")
    d["camera"] = {"width": 320, "height": 240, "K": [[286.2, 0, 160.6], [0, 286.8, 121.0], [0, 0, 1]]}
    d["renders"] = {"count": 4, "viewpoints": {"distance_m": [0.3, 0.4]}}
    d["composites"] = {"count": 2, "instances": [2, 2], "min_visib_fract": 0.6, "viewpoints": {"distance_m": [0.3, 0.4]}}
    (tmp / "s.yaml").write_text(yaml.safe_dump(d))
    return render_dataset(load_spec(tmp / "s.yaml"), RendererFactory("osmesa", 1), workers=1, progress=False), tmp
