"""Round trips a user can guess: export then import with no flags gives the
same data back (poses, K, names, symmetric flags), a split that is not there
is refused naming those that are, and what an export leaves out is said."""

from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pytest
import trimesh

from pvnet_data import DatasetError, PvnetDataError, export_clean_pvnet, export_linemod, open_dataset
from pvnet_data.formats.bop import OBJECTS_FILE
from pvnet_data.formats.common import ImportSettings
from pvnet_data.formats.real import import_dataset
from pvnet_data_app import cli

from conftest import DEMO_OBJECT, LINEMOD_K

CONTINUOUS_Z = {"continuous": [{"axis": [0, 0, 1]}]}


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    """A torus and a can (metres): symmetric objects beside the asymmetric duck."""
    d = tmp_path_factory.mktemp("meshes")
    trimesh.creation.torus(0.05, 0.02).export(d / "torus.ply")
    trimesh.creation.cylinder(0.03, 0.08, sections=48).export(d / "can.ply")
    return d


@pytest.fixture(scope="module")
def three(make_dataset, meshes):
    """Three objects: the duck (asymmetric), a torus marked symmetric without
    symmetries, and a can with its continuous symmetry; 3 renders of each."""
    objects = [dict(DEMO_OBJECT),
               {"id": 2, "name": "torus", "mesh": str(meshes / "torus.ply"), "units": "m", "symmetric": True},
               {"id": 5, "name": "tin", "mesh": str(meshes / "can.ply"), "units": "m", "symmetric": True,
                "symmetries": CONTINUOUS_Z}]
    return make_dataset("three", objects=objects,
                        renders={"count": 3, "viewpoints": {"distance_m": [0.35, 0.6], "center_jitter_px": 10}})


@pytest.fixture(scope="module")
def bop_export(three, tmp_path_factory):
    """``pvnet-data export DS --format bop --out B``, no other flag; the log records."""
    out = tmp_path_factory.mktemp("rt") / "bop"
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logging.getLogger().addHandler(handler)
    try:
        assert cli.main(["export", str(three), "--format", "bop", "--out", str(out), "--quiet", "--gl", "osmesa"]) == 0
    finally:
        logging.getLogger().removeHandler(handler)
    return out, [r.getMessage() for r in records]


@pytest.mark.gl
def test_bop_round_trip_with_default_flags(three, bop_export, tmp_path, caplog, capsys):
    bop, export_log = bop_export
    assert sorted(p.name for p in bop.iterdir() if p.is_dir()) == ["models", "models_eval", "train"]
    # The torus is symmetric without symmetries: models_info.json cannot say so, and the export says that.
    assert any("object 2 (torus) is symmetric (ADD-S) but has no symmetries" in m and OBJECTS_FILE in m
               and "bop_toolkit will evaluate the object as asymmetric" in m for m in export_log), export_log
    info = json.loads((bop / "models" / "models_info.json").read_text())
    assert info["5"]["symmetries_continuous"] == [{"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]}]
    assert "symmetries_continuous" not in info["2"] and "symmetries_discrete" not in info["2"]
    side = json.loads((bop / OBJECTS_FILE).read_text())["objects"]
    assert side == {"1": {"name": "duck", "symmetric": False}, "2": {"name": "torus", "symmetric": True},
                    "5": {"name": "tin", "symmetric": True}}

    with caplog.at_level(logging.INFO):
        rc = cli.main(["import", "bop", str(bop), "--out", str(tmp_path / "back"), "--quiet", "--gl", "osmesa",
                       "--workers", "1"])
    assert rc == 0
    assert f"wrote {tmp_path / 'back'}/train: 9 real samples" in capsys.readouterr().out
    assert any("--split auto: importing train, the only split of this BOP data set" in r.getMessage()
               for r in caplog.records)
    a, b = open_dataset(three), open_dataset(tmp_path / "back")
    assert b.parts == ["train"] and len(b) == len(a) == 9
    for oid in (1, 2, 5):
        assert b.objects[oid]["name"] == a.objects[oid]["name"]
        assert b.objects[oid]["symmetric"] is a.objects[oid]["symmetric"]
    assert [b.objects[k]["symmetric"] for k in (1, 2, 5)] == [False, True, True]
    np.testing.assert_allclose(b.objects[5]["symmetries_continuous"][0]["axis"], [0, 0, 1])
    for sa, sb in zip(a, b):
        np.testing.assert_allclose(sb["K"], sa["K"], atol=1e-12)
        assert [i["obj_id"] for i in sb["instances"]] == [i["obj_id"] for i in sa["instances"]]
        for ia, ib in zip(sa["instances"], sb["instances"]):
            np.testing.assert_allclose(ib["R"], ia["R"], atol=1e-12)
            np.testing.assert_allclose(ib["t"], ia["t"], atol=1e-12)


@pytest.mark.gl
def test_plain_bop_set_takes_symmetric_from_models_info(bop_export, tmp_path, caplog):
    """A BOP data set pvnet-data did not write (LM, LM-O, YCB-V, T-LESS) has no
    side file: an object is symmetric exactly when models_info.json gives it a
    symmetry (discrete, like LM's eggbox, or continuous), named obj_XXXXXX."""
    src = tmp_path / "plain"
    shutil.copytree(bop_export[0], src)
    (src / OBJECTS_FILE).unlink()
    info = json.loads((src / "models" / "models_info.json").read_text())
    info["1"]["symmetries_discrete"] = [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 10.0, 0, 0, 0, 1]]  # 10 mm along z
    info["2"]["symmetries_continuous"] = []  # present but empty, as in BOP's files: no symmetry
    (src / "models" / "models_info.json").write_text(json.dumps(info))
    with caplog.at_level(logging.INFO):
        ds = open_dataset(import_dataset(ImportSettings("bop", src, tmp_path / "in"), _factory(), progress=False))
    assert {k: (o["name"], o["symmetric"]) for k, o in ds.objects.items()} == {
        1: ("obj_000001", True), 2: ("obj_000002", False), 5: ("obj_000005", True)}
    np.testing.assert_allclose(np.reshape(ds.objects[1]["symmetries_discrete"][0], (4, 4))[2, 3], 0.01)  # metres
    assert any(f"no {OBJECTS_FILE} (not a pvnet-data export)" in r.getMessage()
               and r.getMessage().endswith("gives symmetries: 1, 5") for r in caplog.records)


def _scene(folder):
    folder.mkdir(parents=True)
    (folder / "scene_gt.json").write_text("{}")


def test_missing_split_error_names_the_splits_found(tmp_path, capsys):
    bop = tmp_path / "bop"
    _scene(bop / "train" / "000001")
    (bop / "models").mkdir()
    assert ImportSettings("bop", bop, tmp_path / "x").split == "auto"  # the default, in Python as on the command line

    def error(*args):
        assert cli.main(["import", *map(str, args), "--out", str(tmp_path / "out"), "--quiet"]) == 2
        return capsys.readouterr().err

    err = error("bop", bop, "--split", "test")
    assert f"{bop}: no test/ (or test_*/) folder of scenes; this BOP data set has: train (use --split train)" in err
    _scene(bop / "train_pbr" / "000000")
    err = error("bop", bop)
    assert (f"{bop}: this BOP data set has 2 splits: train, train_pbr (use --split train or --split train_pbr); "
            "--split auto (the default) takes a split only when it is the only one") in err
    err = error("bop", bop, "--split", "val")
    assert "no val/ (or val_*/) folder of scenes; this BOP data set has: train, train_pbr (use --split train or " \
           "--split train_pbr)" in err
    _scene(bop / "test_primesense" / "000001")
    _scene(bop / "test_kinect" / "000001")
    err = error("bop", bop, "--split", "test")
    assert "no test/ folder, and 2 test_*/ folders: test_kinect, test_primesense (use --split test_kinect or " \
           "--split test_primesense)" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no split to import: no split folder of scenes" in error("bop", empty)

    lm = tmp_path / "linemod"
    (lm / "cat" / "JPEGImages").mkdir(parents=True)
    trimesh.creation.box((0.05, 0.04, 0.03)).export(lm / "cat" / "cat.ply")
    (lm / "cat" / "train.txt").write_text("0\n")
    (lm / "cat" / "farthest.txt").write_text("0 0 0\n")  # not a split file
    err = error("linemod", lm, "--split", "test")
    assert (f"{lm / 'cat' / 'test.txt'}: file not found: LINEMOD's splits are kept apart, so the split file is "
            "needed; this class folder has: train (use --split train)") in err
    (lm / "cat" / "test.txt").write_text("0\n")
    err = error("linemod", lm)
    assert f"{lm}: this LINEMOD folder has 2 splits: test, train (use --split test or --split train)" in err
    with pytest.raises(DatasetError, match=r"this LINEMOD folder has 2 splits"):
        import_dataset(ImportSettings("linemod", lm, tmp_path / "y"), None, progress=False)


@pytest.mark.gl
def test_linemod_export_warns_of_skipped_images(make_dataset, tmp_path, caplog):
    """Images with several instances of the object cannot be in LINEMOD's or
    clean-pvnet's layouts (one mask per image): skipped, counted in a
    warning with the reason, listed in index.json; the LINEMOD export imports
    back with no --split."""
    root = make_dataset("lm-skip", camera={"width": 640, "height": 480, "K": LINEMOD_K},
                        renders={"count": 2, "viewpoints": {"distance_m": [0.5, 0.7]}},
                        composites={"count": 2, "instances": [2, 2], "scale": [0.9, 1.1], "min_visib_fract": 0.0,
                                    "viewpoints": {"distance_m": [0.5, 0.7]}})
    with caplog.at_level(logging.WARNING):
        out = export_linemod(root, tmp_path / "lm", progress=False)
    index = json.loads((out / "index.json").read_text())
    assert len(index["exported"]) == 2 and len(index["skipped"]) == 2
    assert index["skipped"][0]["why"] == "2 instances of object 1"
    expected = (f"{root}: skipped 2 image(s) that hold several instances of object 1: LINEMOD's layout has one mask "
                "per image, which would call the other instances background (index.json lists them)")
    assert [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING] == [expected]
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        export_clean_pvnet(root, tmp_path / "custom", progress=False)
    assert [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING] == [
        expected.replace("LINEMOD's layout", "clean-pvnet's custom layout")]

    back = open_dataset(import_dataset(ImportSettings("linemod", out, tmp_path / "back"), _factory(), progress=False))
    assert back.parts == ["train"] and len(back) == 2
    a = open_dataset(root / "renders")
    for sa, sb in zip(a, back):
        np.testing.assert_allclose(sb["instances"][0]["R"], sa["instances"][0]["R"], atol=1e-9)
        np.testing.assert_allclose(sb["instances"][0]["t"], sa["instances"][0]["t"], atol=1e-9)

    with pytest.raises(PvnetDataError, match=r"--class bowl: one of LINEMOD's 15 objects, but not of the 13 LINEMOD "
                                             r"classes that clean-pvnet's LINEMOD code knows \(ape, .*, phone\)"):
        export_linemod(root, tmp_path / "bowl", cls="bowl", progress=False)
    with pytest.raises(PvnetDataError, match=r"--class bunny: not one of the 13 LINEMOD classes"):
        export_linemod(root, tmp_path / "bunny", cls="bunny", progress=False)
    assert not (tmp_path / "bowl").exists() and not (tmp_path / "bunny").exists()


def _factory():
    from pvnet_data.renderers import RendererFactory

    return RendererFactory("osmesa", 1)


def test_a_spec_takes_its_objects_from_a_bop_models_folder(make_dataset, tmp_path):
    """An export's models/ folder as a spec's objects: the same names, flags and
    geometry as the data set it came from (the diameter, computed again from the
    mm mesh, agrees to float rounding), for renders and every other part."""
    import yaml

    from pvnet_data import SpecError, export_bop
    from pvnet_data.renderers import RendererFactory
    from pvnet_data.spec import load_spec

    from conftest import tiny_spec_dict

    src = make_dataset("bop-objects", **{"renders.count": 2, "objects.0.symmetries": {"continuous": [{"axis": [0, 0, 1]}]},
                                         "objects.0.symmetric": True})
    bop = export_bop(src, tmp_path / "bop", RendererFactory("osmesa", 1), progress=False)
    spec = tiny_spec_dict(tmp_path / "out", **{"renders.count": 2})
    spec["objects"] = {"bop_models": str(bop / "models")}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(spec))
    loaded = load_spec(tmp_path / "s.yaml")
    (obj,) = loaded.objects
    original = open_dataset(src).objects[1]
    assert (obj.id, obj.name, obj.units, obj.symmetric) == (1, original["name"], "mm", True)
    assert obj.symmetries.continuous[0].axis == (0.0, 0.0, 1.0)
    assert loaded.to_dict()["objects"][0]["mesh"].endswith("models/obj_000001.ply")
    from pvnet_data.assets.models import spec_models

    (model,) = spec_models(loaded)
    assert abs(model.info.diameter - original["diameter"]) < 1e-6
    spec["objects"] = {"bop_models": str(bop / "models"), "ids": [7]}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(spec))
    with pytest.raises(SpecError, match=r"objects\.ids: objects \[7\] are not in .*models_info.json \(it has \[1\]\)"):
        load_spec(tmp_path / "s.yaml")
    # An empty list is not "every object": refused, naming the --set item that made it.
    with pytest.raises(SpecError, match=r"^--set objects.ids=\[\]: expected at least one object id, got an empty "
                                        r"list \(leave ids out for every object"):
        load_spec(tmp_path / "s.yaml", ["objects.ids=[]"])
    with pytest.raises(SpecError, match=r"^--set objects.ids=\[1, 1\]: objects \[1\] are listed more than once"):
        load_spec(tmp_path / "s.yaml", ["objects.ids=[1, 1]"])
