"""The data set report: view angles recovered from the stored poses agree with
the sampling parameters each render recorded; the page and its JSON are written."""

from __future__ import annotations

import json

import pytest

from pvnet_data import open_dataset
from pvnet_data.reports.stats import compute_stats, write_report

pytestmark = pytest.mark.gl


def test_report_numbers_and_page(make_dataset, tmp_path):
    pytest.importorskip("matplotlib", reason="the report's plots need matplotlib (the train extra)")
    root = make_dataset("stats", renders={"count": 12, "viewpoints": {"distance_m": [0.3, 0.6], "center_jitter_px": 0}})
    stats, tab, (el, az, dist, roll), _ = compute_stats(root)
    ds = open_dataset(root)
    for i, s in enumerate(ds):
        v = s["params"]["view"]
        assert abs(el[i] - v["elevation_deg"]) < 1e-6
        assert abs(((az[i] - v["azimuth_deg"]) + 180) % 360 - 180) < 1e-6
        assert abs(dist[i] - v["distance_m"]) < 1e-9  # the camera is that far from the object's centre
        assert abs(((roll[i] - v["inplane_deg"]) + 180) % 360 - 180) < 1e-6
    assert stats["samples"] == 12 and stats["instances_per_image"] == {"0": 0, "1": 12}
    page = write_report(root, tmp_path / "report")
    text = page.read_text()
    assert "views_1.png" in text and "stats.json" in text
    saved = json.loads((tmp_path / "report" / "stats.json").read_text())
    assert saved["objects"]["1"]["instances"] == 12
    assert 0 < saved["objects"]["1"]["keypoints_in_image_fract"] <= 1
    for name in ("views_1.png", "poses.png", "counts.png"):
        assert (tmp_path / "report" / name).stat().st_size > 5000
