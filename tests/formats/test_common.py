"""The importers' shared checks, pure."""

from __future__ import annotations

from pvnet_data.formats.common import check_units


def test_unit_guard_names_the_likely_unit():
    assert "likely in millimetres" in check_units("m.ply", 106.0, "m")
    assert "likely in metres" in check_units("m.ply", 0.000106, "mm")
    assert check_units("m.ply", 0.106, "m") is None
