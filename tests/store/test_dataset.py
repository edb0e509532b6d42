"""Reading data sets (pvnet_data.store.dataset): open_dataset on a data set or
one of its parts, the samples' fields, shapes and types, indexing and slices,
and the folders that are not data sets named."""

from __future__ import annotations

import numpy as np
import pytest

from pvnet_data import open_dataset
from pvnet_data.errors import DatasetError

pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def reference(make_dataset):
    """A tiny data set: 10 renders in shards of 4 (the same as tests/generation/test_render_job.py's)."""
    root = make_dataset("ref")
    return root.parent / "spec.yaml", root


def test_reader_api(reference):
    _, root = reference
    ds = open_dataset(root)
    part = open_dataset(root / "renders")
    assert len(ds) == len(part) == 10
    s = ds[3]
    assert s["rgb"].shape == (120, 160, 3) and s["rgb"].dtype == np.uint8
    assert s["depth"].shape == (120, 160) and s["depth"].dtype == np.float32
    assert s["mask"].dtype == np.uint16 and set(np.unique(s["mask"])) <= {0, 1}
    assert s["K"].shape == (3, 3) and s["kind"] == "render" and s["id"] == "renders/000003"
    inst = s["instances"][0]
    assert inst["obj_id"] == 1 and inst["R"].shape == (3, 3) and inst["t"].shape == (3,)
    assert inst["keypoints_2d"].shape == (9, 2)
    for key in ("visib_fract", "px_count_all", "px_count_visib", "bbox_obj", "bbox_visib", "K"):
        assert key in inst
    np.testing.assert_allclose(inst["R"] @ inst["R"].T, np.eye(3), atol=1e-12)
    assert ds.objects[1]["keypoints_3d"].shape == (9, 3)
    assert ds[-1]["id"] == "renders/000009" and len(ds[2:5]) == 3
    with pytest.raises(IndexError, match="sample 10 out of range for a data set of 10"):
        ds[10]
    # Samples are distinct images.
    digests = {hash(ds[i]["rgb"].tobytes()) for i in range(len(ds))}
    assert len(digests) == len(ds)


def test_open_dataset_errors(tmp_path, reference):
    _, root = reference
    with pytest.raises(DatasetError, match="no such folder"):
        open_dataset(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="expected a pvnet-data data set folder"):
        open_dataset(tmp_path / "empty")
