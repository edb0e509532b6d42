"""Every truncated target shows: a window that holds the drawn share of the
target's whole silhouette but none of its visible pixels (hidden by another
instance of a composite, or beyond the source image) is skipped, never kept as
a target with an empty mask. Runs the real jobs with the ray-cast renderer."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from pvnet_data import TruncateSettings, open_dataset, render_dataset, truncate_dataset
from pvnet_data.spec import load_spec

from conftest import tiny_spec_dict


@pytest.mark.slow
def test_no_truncated_target_has_zero_visible_pixels(tmp_path):
    pytest.importorskip("embreex", reason="the ray-cast renderer needs embreex (the test extra)")
    from raycast import RaycastFactory

    # Crowded composites and objects reaching past the 160x120 image, cut into 48x48 windows:
    # before the fix, 2 of 198 targets of this very set had no visible pixel.
    spec = tmp_path / "s.yaml"
    spec.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "ds", **{
        "renders.count": 40, "renders.viewpoints": {"distance_m": [0.25, 0.4], "center_jitter_px": 70},
        "composites": {"count": 40, "instances": [3, 5], "min_visib_fract": 0.1, "scale": [1.0, 1.4]}})))
    root = render_dataset(load_spec(spec), RaycastFactory(), workers=1, progress=False)
    settings = TruncateSettings(source=root, out=tmp_path / "tr", size=(48, 48), shard_size=64, image_format="png")
    ds = open_dataset(truncate_dataset(settings, RaycastFactory(), progress=False))
    table = ds.instance_table()
    first = np.r_[True, table["sample"][1:] != table["sample"][:-1]]  # each crop's target is its first instance
    assert first.sum() == len(ds) > 150
    assert (table["px_count_visib"][first] > 0).all()
    for i in range(0, len(ds), 17):  # and the stored mask agrees: the target's label is there
        assert np.count_nonzero(ds[i]["mask"] == 1) == ds[i]["instances"][0]["px_count_visib"] > 0
