"""Truncation: every kept sample holds its in-window fraction of the *whole*
projected silhouette within the range (measured by ray casting), with exact
shifted intrinsics; samples that cannot reach it are skipped and counted; the
window arithmetic, pure, against counting."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from pvnet_data import open_dataset
from pvnet_data.assets.models import load_model
from pvnet_data.generation.truncation import TruncateSettings, in_window_fractions, truncate_dataset
from pvnet_data.renderers import RendererFactory

from conftest import DEMO_MESH
from raycast import raycast

FACTORY = RendererFactory("osmesa", 1)


@pytest.fixture(scope="module")
def source(make_dataset, tmp_path_factory):
    src = make_dataset("trunc", camera={"width": 200, "height": 150,
                                        "K": [[180.0, 0, 100.2], [0, 181.0, 74.6], [0, 0, 1]]},
                       renders={"count": 8, "viewpoints": {"distance_m": [0.25, 0.4], "center_jitter_px": 20}})
    return src, tmp_path_factory.mktemp("trunc-out")


@pytest.mark.gl
def test_fractions_hold_the_range_measured_by_raycasting(source):
    src, tmp = source
    out = truncate_dataset(TruncateSettings(src, tmp / "t", (0.4, 0.6), (96, 80), seed=3, shard_size=4), FACTORY,
                           workers=1, progress=False)
    ds = open_dataset(out)
    mesh = load_model(DEMO_MESH, "m").mesh
    assert len(ds) >= 6 and ds[0]["kind"] == "truncated"
    for s in ds:
        inst = s["instances"][0]
        assert s["rgb"].shape == (80, 96, 3)
        # The whole silhouette on a wide canvas around the crop, in the crop's pixel frame.
        hit, _ = raycast(mesh, inst["R"], inst["t"], inst["K"], 96 + 400, 80 + 400, -200, -200)
        inside = hit[200:280, 200:296].sum()
        frac = inside / hit.sum()
        assert 0.4 - 0.01 <= frac <= 0.6 + 0.01, (s["id"], frac)  # the range, up to boundary pixels
        assert 0.4 <= s["params"]["in_window_fract"] <= 0.6
        assert abs(inst["px_count_all"] - hit.sum()) <= max(3, 0.005 * hit.sum())
        # The mask is the silhouette's part in the window (a lone render: nothing occludes).
        got = s["mask"] == 1
        assert np.count_nonzero(got ^ hit[200:280, 200:296]) <= max(3, 0.01 * got.sum())
        kp3 = ds.objects[inst["obj_id"]]["keypoints_3d"]
        exp, _ = cv2.projectPoints(kp3, cv2.Rodrigues(inst["R"])[0], inst["t"], inst["K"], None)
        np.testing.assert_allclose(inst["keypoints_2d"], exp.reshape(-1, 2), atol=1e-6)
        X, Y = s["params"]["window_xywh"][:2]
        src_sample = open_dataset(src)[int(s["params"]["source"].split("/")[1])]
        np.testing.assert_allclose(s["K"][:2, 2], src_sample["K"][:2, 2] - [X, Y])
        assert inst["visib_fract"] == pytest.approx(got.sum() / inst["px_count_all"])
    outside = [s for s in ds if (s["instances"][0]["keypoints_2d"] < 0).any()
               or (s["instances"][0]["keypoints_2d"][:, 0] >= 96).any()
               or (s["instances"][0]["keypoints_2d"][:, 1] >= 80).any()]
    assert outside  # keypoints outside the crop are kept, not clipped


@pytest.mark.gl
def test_unreachable_samples_are_skipped_and_counted(source):
    src, tmp = source
    out = truncate_dataset(TruncateSettings(src, tmp / "tiny", (0.4, 0.6), (8, 8), shard_size=4), FACTORY,
                           workers=1, progress=False)
    m = json.loads((out / "dataset.json").read_text())
    part = m["parts"]["truncated"]
    assert part["complete"] and part["count"] == 0 and part["skipped"] == part["planned"] == 8
    assert len(open_dataset(out)) == 0


@pytest.mark.gl
def test_deterministic_and_resumable(source):
    src, tmp = source
    settings = TruncateSettings(src, tmp / "d1", (0.4, 0.6), (96, 80), seed=5, shard_size=3)
    a = truncate_dataset(settings, FACTORY, workers=2, progress=False)
    b = truncate_dataset(TruncateSettings(src, tmp / "d2", (0.4, 0.6), (96, 80), seed=5, shard_size=3), FACTORY,
                         workers=1, progress=False)
    from pvnet_data.store.files import file_sha256

    assert [file_sha256(p) for p in sorted((a / "truncated").glob("*.h5"))] == \
        [file_sha256(p) for p in sorted((b / "truncated").glob("*.h5"))]
    (a / "truncated" / "shard-00001.h5").unlink()
    truncate_dataset(settings, FACTORY, workers=1, progress=False)
    assert [file_sha256(p) for p in sorted((a / "truncated").glob("*.h5"))] == \
        [file_sha256(p) for p in sorted((b / "truncated").glob("*.h5"))]
    m = json.loads((a / "dataset.json").read_text())
    assert m["source"]["path"] == str(src) and m["truncation"]["visible"] == [0.4, 0.6]


@pytest.mark.gl
def test_stored_silhouettes_are_reused_only_where_exact(make_dataset, tmp_path, monkeypatch):
    """A wholly visible instance of a render or rendered composite takes its
    whole silhouette from its stored mask instead of a render: the truncated
    set is byte for byte the one that renders every silhouette, and fewer
    silhouettes are rendered."""
    import pvnet_data.generation.truncation as truncation
    from pvnet_data.store.files import file_sha256

    src = make_dataset("trunc-mixed", camera={"width": 200, "height": 150,
                                              "K": [[180.0, 0, 100.2], [0, 181.0, 74.6], [0, 0, 1]]},
                       renders={"count": 10, "viewpoints": {"distance_m": [0.25, 0.4], "center_jitter_px": 60}},
                       composites={"count": 6, "instances": [2, 4], "min_visib_fract": 0.0,
                                   "viewpoints": {"distance_m": [0.3, 0.5]}})
    table = open_dataset(src).instance_table()
    whole = int(np.sum(table["px_count_visib"] == table["px_count_all"]))
    assert 0 < whole < len(table["obj_id"])  # both paths are taken
    rendered = []
    real = truncation.whole_silhouette
    monkeypatch.setattr(truncation, "whole_silhouette", lambda *a: rendered.append(1) or real(*a))

    def make(out):
        rendered.clear()
        root = truncate_dataset(TruncateSettings(src, out, (0.4, 0.6), (96, 80), seed=2, shard_size=8), FACTORY,
                                workers=1, progress=False)
        return [file_sha256(p) for p in sorted((root / "truncated").glob("*.h5"))], len(rendered)

    reused, n_reused = make(tmp_path / "reused")
    monkeypatch.setattr(truncation, "exact_mask_parts", lambda ds: {})
    every, n_every = make(tmp_path / "every")
    assert reused == every
    assert n_reused < n_every


def test_in_window_fractions_by_summed_area_table():
    rng = np.random.default_rng(0)
    sil = rng.random((13, 17)) > 0.5
    frac, X0, Y0 = in_window_fractions(sil, 40, 30, 5, 4)
    for (j, i) in [(0, 0), (3, 7), (frac.shape[0] - 1, frac.shape[1] - 1), (10, 2)]:
        X, Y = X0 + i, Y0 + j
        canvas = np.zeros((100, 100), bool)
        canvas[30:43, 40:57] = sil
        assert frac[j, i] == pytest.approx(canvas[Y:Y + 4, X:X + 5].sum() / sil.sum())
