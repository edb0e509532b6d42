"""An object id names one object: evaluate refuses a model trained on another
object under the same id (or with --allow-other-objects warns and evaluates),
and accepts the same object however its mesh was exported; runs saved before
mesh digests were recorded still load and are checked by their geometry."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pvnet_data.pvnet.objects import mesh_digest, object_mesh, other_objects, same_object

TORUS_MM, CYLINDER_MM = 110.0, 84.9


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    """A torus (110 mm across), the same torus exported again (another file
    format, vertex order and face order), a cylinder of another diameter and
    one of the torus's diameter."""
    trimesh = pytest.importorskip("trimesh")
    folder = tmp_path_factory.mktemp("meshes")
    torus = trimesh.creation.torus(major_radius=0.04, minor_radius=0.015)
    torus.export(folder / "torus.ply")
    perm = np.random.default_rng(0).permutation(len(torus.vertices))
    again = trimesh.Trimesh(torus.vertices[perm], np.argsort(perm)[torus.faces][::-1], process=False)
    again.export(folder / "torus_again.obj")
    trimesh.creation.cylinder(radius=0.03, height=0.06).export(folder / "cylinder.ply")
    trimesh.creation.cylinder(radius=0.04, height=math.sqrt(0.11 ** 2 - 0.08 ** 2)).export(folder / "cylinder_110.ply")
    return {name: folder / f"{name}.{'obj' if name == 'torus_again' else 'ply'}"
            for name in ("torus", "torus_again", "cylinder", "cylinder_110")}


def entry(path):
    """A data set's object entry for the mesh at ``path`` (as a manifest has it)."""
    from pvnet_data.assets.models import load_model

    return {**load_model(path, "m", obj_id=1, name=path.stem).info.to_json(), "model_path": str(path)}


def test_the_same_mesh_is_the_same_object_however_it_was_exported(meshes):
    torus, again = entry(meshes["torus"]), entry(meshes["torus_again"])
    mine, theirs = object_mesh(torus), object_mesh(again)
    assert mine.digest != theirs.digest  # another file: another digest...
    kp = np.asarray(torus["keypoints_3d"])
    assert same_object(torus["diameter"], kp, mine.digest, torus, mine) is None
    assert same_object(torus["diameter"], kp, mine.digest, again, theirs) is None  # ...but the same surface
    assert same_object(torus["diameter"], kp, None, again, theirs) is None  # a run without digests
    assert mesh_digest(mine.vertices, mine.faces) == mine.digest and len(mine.digest) == 64


def test_another_object_under_the_same_id_is_named_with_why(meshes):
    torus = entry(meshes["torus"])
    kp, d = np.asarray(torus["keypoints_3d"]), torus["diameter"]
    small, same_size = entry(meshes["cylinder"]), entry(meshes["cylinder_110"])
    assert same_object(d, kp, None, small, object_mesh(small)) == "the diameters differ by 22.9 %"
    assert abs(same_size["diameter"] - d) < 1e-6  # only the surface tells these two apart
    why = same_object(d, kp, object_mesh(entry(meshes["torus"])).digest, same_size, object_mesh(same_size))
    assert why.startswith("another surface: the model's keypoints lie up to ") and "mm off it" in why
    assert same_object(d, kp, None, same_size, None) == "other keypoints, and no model file to compare the surface with"


def test_old_model_files_without_digests_still_load_and_are_checked(meshes):
    from pvnet_data.pvnet.data import ClassTable

    torus, small = entry(meshes["torus"]), entry(meshes["cylinder"])
    table = ClassTable((1,), (np.asarray(torus["keypoints_3d"]),), (torus["diameter"],), ("torus",))
    old = table.to_json()
    assert "mesh_digests" not in old and ClassTable.from_json(old).digests is None
    new = ClassTable(*[getattr(table, f) for f in ("obj_ids", "keypoints_3d", "diameters", "names")], ("ab" * 32,))
    assert ClassTable.from_json(json.loads(json.dumps(new.to_json()))).digests == ("ab" * 32,)
    with pytest.raises(ValueError, match="2 mesh digests for 1 objects"):
        ClassTable.from_json({**old, "mesh_digests": ["a", "b"]})
    assert other_objects(table, {1: torus}, {1: object_mesh(torus)}) == []
    assert other_objects(table, {1: small, 2: torus}, {1: object_mesh(small)}) == [
        (1, "the diameters differ by 22.9 %")]


# ---------------------------------------------------------------------------------------------- end to end


def _cli(capfd, *args):
    from pvnet_data_app import cli

    rc = cli.main([*map(str, args)])
    out, err = capfd.readouterr()
    assert "Traceback" not in err
    return rc, out, err


@pytest.fixture(scope="module")
def torus_run(make_dataset, meshes, tmp_path_factory):
    """A run trained (one step at 32x32) on a torus, obj 1, and data sets whose
    obj 1 is each of the meshes."""
    torch = pytest.importorskip("torch")  # noqa: F841
    from pvnet_data_app import cli

    data = {name: make_dataset(f"obj_{name}", objects=[{"id": 1, "name": name, "mesh": str(path), "units": "m"}],
                               **{"renders.count": 2}) / "renders" for name, path in meshes.items()}
    run = tmp_path_factory.mktemp("torus_run") / "run"
    assert cli.main(["train", "--data", str(data["torus"]), "--out", str(run), "--epochs", "1", "--batch-size", "2",
                     "--steps-per-epoch", "1", "--input-size", "32x32", "--workers", "0", "--device", "cpu",
                     "--quiet"]) == 0
    return run, data


@pytest.mark.torch
@pytest.mark.slow
def test_evaluate_refuses_a_model_of_other_objects_unless_allowed(capfd, caplog, tmp_path, torus_run):
    run, data = torus_run
    settings = json.loads((run / "settings.json").read_text())
    assert len(settings["classes"]["mesh_digests"][0]) == 64  # the run records what it was trained on
    for name, why in (("cylinder", "the diameters differ by 22.9 %"), ("cylinder_110", "another surface: ")):
        rc, out, err = _cli(capfd, "evaluate", "--model", run, "--data", data[name], "--out", tmp_path / name)
        assert rc == 2, (out, err)
        diameter = CYLINDER_MM if name == "cylinder" else TORUS_MM
        assert err.startswith(f"pvnet-data evaluate: error: {data[name]}: the model {run} was trained on other "
                              f"objects: obj 1 is '{name}' here (diameter {diameter:.1f} mm), 'torus' in the model "
                              f"(diameter {TORUS_MM:.1f} mm): {why}"), err
        assert "or pass --allow-other-objects to evaluate anyway" in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / name).exists() and not (run / "eval").exists()  # refused before writing
    out_dir = tmp_path / "anyway"
    rc, out, err = _cli(capfd, "evaluate", "--model", run, "--data", data["cylinder"], "--out", out_dir,
                        "--allow-other-objects", "--quiet", "--limit", "2")
    assert rc == 0, err
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert any("obj 1 is 'cylinder' here" in w and "evaluating anyway (--allow-other-objects)" in w for w in warned)
    caplog.clear()
    row = json.loads((out_dir / "results.json").read_text())["objects"][0]
    assert row["name"] == "cylinder" and row["instances"] == 2
    assert all(v is None or (isinstance(v, (int, float)) and math.isfinite(v)) for v in row.values()
               if not isinstance(v, str))
    assert row["mean_add_mm"] is None or row["mean_add_mm"] < 1e5  # never an ADD of a pose run off to infinity
    rc, _, err = _cli(capfd, "evaluate", "--model", run, "--data", data["torus_again"], "--out", tmp_path / "again",
                      "--quiet", "--limit", "1")
    assert rc == 0 and "other objects" not in err + caplog.text, err  # the same torus, exported again


@pytest.mark.torch
@pytest.mark.slow
def test_a_run_saved_before_mesh_digests_is_checked_by_its_geometry(capfd, caplog, tmp_path, torus_run):
    import shutil

    import torch

    run, data = torus_run
    old = tmp_path / "old_run"
    shutil.copytree(run, old)
    state = torch.load(old / "model.pt", weights_only=True)
    del state["classes"]["mesh_digests"]
    torch.save(state, old / "model.pt")
    rc, _, err = _cli(capfd, "evaluate", "--model", old, "--data", data["torus"], "--out", tmp_path / "same",
                      "--quiet", "--limit", "1")
    assert rc == 0 and "other objects" not in err + caplog.text, err
    rc, _, err = _cli(capfd, "evaluate", "--model", old, "--data", data["cylinder_110"], "--out", tmp_path / "other")
    assert rc == 2 and "obj 1 is 'cylinder_110' here" in err and "another surface" in err, err
    assert not (tmp_path / "other").exists()


@pytest.mark.torch
@pytest.mark.slow
def test_predict_draws_no_box_of_an_object_its_training_data_no_longer_holds(capfd, tmp_path, torus_run):
    """predict needs no data set for its poses; its pictures take the 3D boxes
    from the run's training data sets, and one made again since with another
    object under the id gives no box (a note says so), not a wrong one."""
    import shutil

    import cv2

    from pvnet_data import open_dataset

    run, data = torus_run
    s = open_dataset(data["torus"])[0]
    image = tmp_path / "img.png"
    cv2.imwrite(str(image), s["rgb"][..., ::-1])
    K = f"{s['K'][0, 0]},{s['K'][1, 1]},{s['K'][0, 2]},{s['K'][1, 2]}"
    remade = tmp_path / "remade_run"
    shutil.copytree(run, remade)
    settings = json.loads((remade / "settings.json").read_text())
    (remade / "settings.json").write_text(json.dumps({**settings, "data": [str(data["cylinder_110"])]}))
    for model, out in ((run, tmp_path / "pred"), (remade, tmp_path / "pred_remade")):
        rc, _, err = _cli(capfd, "predict", "--model", model, image, "--K", K, "--out", out)
        assert rc == 0, err
        poses = json.loads((out / "poses.json").read_text())
        drawn = (out / "img_pose.png").is_file()
        if model == run:
            assert "note" not in err and drawn and poses[0]["image"] == str(image)
        else:
            assert f"note: {data['cylinder_110']}: obj 1 is another object there now than the model's (another " \
                   "surface" in err and not drawn, err
