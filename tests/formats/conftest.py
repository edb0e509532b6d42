"""What the format tests share: one data set of renders and composites with
JPEG colour, its BOP-webdataset export and its scenewise BOP export, which
test_bop_webdataset.py (out) and test_bop_webdataset_import.py (in) both
judge, made once per session. Tests read them and write elsewhere."""

from __future__ import annotations

import pytest

from conftest import composite_changes

WDS_SOURCE = {**composite_changes(count=5), "renders.count": 4, "output.image_format": "jpg"}


@pytest.fixture(scope="session")
def wds_source(make_dataset):
    return make_dataset("wds", **WDS_SOURCE)


@pytest.fixture(scope="session")
def wds_export(wds_source, tmp_path_factory):
    from pvnet_data.formats.bop_webdataset import export_bop_webdataset
    from pvnet_data.renderers import RendererFactory

    return export_bop_webdataset(wds_source, tmp_path_factory.mktemp("wds") / "w", RendererFactory("osmesa", 1),
                                 maxcount=4, seed=3, progress=False)


@pytest.fixture(scope="session")
def wds_bop_export(wds_source, tmp_path_factory):
    from pvnet_data import export_bop
    from pvnet_data.renderers import RendererFactory

    return export_bop(wds_source, tmp_path_factory.mktemp("bop") / "b", RendererFactory("osmesa", 1), progress=False)
