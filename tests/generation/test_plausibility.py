"""Implausible sizes and empty labels are caught: swapped units are refused before
rendering, a part whose samples are mostly empty is never called complete, and a
composite never keeps an instance with no visible pixel."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from pvnet_data import render_dataset
from pvnet_data.errors import DatasetError, SpecError
from pvnet_data.generation.composites import Layer, too_hidden
from pvnet_data.generation.plausibility import size_problems
from pvnet_data.generation.tiles import ObjectRender
from pvnet_data.placed import Placed
from pvnet_data.spec import load_spec
from pvnet_data.store.manifest import read_manifest

from conftest import LINEMOD_K, tiny_spec_dict


def test_the_apparent_size_bounds():
    # A 0.1 m object at 0.5-1 m through f = 573: 57 to 115 px across, nothing to say.
    assert size_problems("duck", "objects[0]", 0.1, "m", (0.5, 1.0), "d", LINEMOD_K, 640, 480) == ([], [])
    # The same object in mm declared as m: 100 m across, the camera always inside it.
    errors, _ = size_problems("box", "objects[0]", 100.0, "m", (0.5, 1.0), "renders.viewpoints.distance_m",
                              LINEMOD_K, 640, 480)
    assert "camera is always inside" in errors[0] and "is the mesh in mm? Set objects[0].units" in errors[0]
    # A 0.1 m object in m declared as mm: 0.1 mm across, a tenth of a pixel.
    errors, _ = size_problems("torus", "objects[1]", 1e-4, "mm", (0.5, 1.0), "d", LINEMOD_K, 640, 480)
    assert "0.11 pixels across, so every mask would be empty" in errors[0] and "is the mesh in m?" in errors[0]
    # Large but outside the camera: a warning, as is an object of a few pixels.
    _, warnings = size_problems("hall", "objects[0]", 4.0, "m", (2.1, 2.5), "d", LINEMOD_K, 640, 480)
    assert "more than the image's diagonal" in warnings[0]
    _, warnings = size_problems("grain", "objects[0]", 0.003, "m", (0.5, 1.0), "d", LINEMOD_K, 640, 480)
    assert "only about 3.4 pixels across" in warnings[0]
    # Composites scale the distances: a 1.25 scale brings 0.5 m to 0.4 m.
    _, warnings = size_problems("grain", "objects[0]", 0.003, "m", (0.5, 1.0), "d", LINEMOD_K, 640, 480,
                                scale=(0.8, 1.25))
    assert "nearest distance (0.4 m)" in warnings[0]


def _meshes(folder: Path) -> tuple[Path, Path]:
    box = folder / "box_mm.ply"  # 70 x 50 x 40 mm, written in millimetres
    trimesh.creation.box((70.0, 50.0, 40.0)).export(box)
    torus = folder / "torus_m.ply"  # 11 cm across, written in metres
    trimesh.creation.torus(0.04, 0.015).export(torus)
    return box, torus


@pytest.mark.parametrize("units, field, says", [
    (("m", "m"), "objects[0].units", "box has a diameter of 94.8683 m with units: m, but "
                                     "renders.viewpoints.distance_m is at most 0.6 m, so the camera is always inside"),
    (("mm", "mm"), "objects[1].units", "torus has a diameter of 0.00011 m with units: mm: even at the nearest "
                                       "distance (0.35 m) it is 0.045 pixels across")])
def test_swapped_units_are_refused_before_anything_is_written(tmp_path, units, field, says):
    box, torus = _meshes(tmp_path)
    objects = [{"id": 1, "name": "box", "mesh": str(box), "units": units[0]},
               {"id": 2, "name": "torus", "mesh": str(torus), "units": units[1], "symmetric": True}]
    spec_file = tmp_path / "mine.yaml"
    spec_file.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", objects=objects)))
    with pytest.raises(SpecError) as err:
        render_dataset(load_spec(spec_file), renderer_factory=None, progress=False)
    assert str(err.value).startswith(f"{spec_file}: {field}: ") and says in str(err.value)
    assert not (tmp_path / "out").exists()


def test_a_mostly_empty_part_is_not_complete(tmp_path, caplog):
    pytest.importorskip("embreex", reason="the ray-cast renderer needs embreex (the test extra)")
    from raycast import RaycastFactory

    # A 1.1 mm bead 0.15 to 0.6 m away through f = 143: just over a pixel across at its nearest, so it
    # passes the size check (with a warning), but under a pixel at most distances: most masks are empty.
    bead = tmp_path / "bead.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=0.00055).export(bead)
    spec_file = tmp_path / "bead.yaml"
    spec_file.write_text(yaml.safe_dump(tiny_spec_dict(tmp_path / "out", **{
        "objects": [{"id": 1, "name": "bead", "mesh": str(bead), "units": "m"}], "renders.count": 16,
        "renders.viewpoints": {"distance_m": [0.15, 0.6]}})))
    with caplog.at_level(logging.WARNING), pytest.raises(DatasetError) as err:
        render_dataset(load_spec(spec_file), RaycastFactory(), workers=1, progress=False)
    assert "only about" in caplog.text  # warned before rendering
    message = str(err.value)
    assert message.startswith(f"{tmp_path / 'out' / 'renders'}: ") and "of 16 samples show no pixel" in message
    assert "objects[].units" in message
    part = read_manifest(tmp_path / "out").parts["renders"]
    assert not part.complete and part.count == 16  # the shards are kept, the part is not called complete


def test_an_instance_with_no_visible_pixel_is_never_kept():
    def layer(visible_px: int, px_all: int, obj_id=1) -> Layer:
        visible = np.zeros((4, 4), bool)
        visible.flat[:visible_px] = True
        drawn = ObjectRender(Placed(np.zeros((4, 4, 3), np.uint8), 0, 0), None, Placed(visible, 0, 0), px_all,
                             [0, 0, 4, 4])
        lay = Layer(drawn, obj_id, np.eye(3), np.zeros(3), np.eye(3))
        lay.visible = visible
        return lay

    # The bug: an instance whose whole silhouette is empty (px_count_all 0: off the image, or
    # a camera inside it) passed `visible < min_visib_fract * px_count_all` as 0 < 0.
    assert too_hidden(layer(0, 0), 0.1) and too_hidden(layer(0, 0), 0.0)
    assert too_hidden(layer(1, 20), 0.1) and not too_hidden(layer(2, 20), 0.1)
    assert not too_hidden(layer(0, 0, obj_id=None), 0.1)  # distractors are never annotated
